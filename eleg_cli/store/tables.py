"""Samples as Parquet: one part file per chunk of rows, flat columns named with units.

Time (`t_s`) is float64; every signal is float32. float32 keeps 24 bits of mantissa, a relative
6e-8: 6e-8 rad on a joint angle against the output encoder's 6e-6 rad (2^20 counts per turn),
about 1 µA on a current against the drives' 1 mA, 1e-5 W on a power of 100 W. What a run
computes from its rows (summary.json, the controller) uses them in float64 before they are
stored; an analysis of the stored rows agrees with it to well under 1e-6 (tested)."""

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from eleg_cli import names
from eleg_cli.errors import ElegError
from eleg_cli.store.layout import PART_GLOB, part_name, write_atomic
from eleg_cli.store.resolution import quanta, quantize

if TYPE_CHECKING:  # pandas is imported by what reads runs, not by a run that writes one
    import pandas as pd

# format 1 → 2: the ESB torque columns were renamed so that each name says what it is
FORMAT_1_RENAMES = {f"tau_esb_{j}_Nm": names.tau_esb_total(j) for j in names.JOINTS} | {
    f"tau_esb_{e}_on_{j}_Nm": names.tau_esb_on(e, j) for e in names.ESB_SLOTS for j in names.JOINTS
}


TIME_UTC = "time_utc"  # the absolute time of each sample: the run's UTC start plus t_s


def samples_schema(columns: list[str], metadata: dict[str, str]) -> pa.Schema:
    """Columns with their unit as field metadata (float64 time, float32 signals), then
    `time_utc` (timestamp, ns, UTC), and the run's key-value metadata (`eleg.*`)."""
    fields = [  # metadata by keyword: pa.field's third positional argument is `nullable`
        pa.field(
            c,
            pa.float64() if c == names.TIME else pa.float32(),
            metadata={"unit": names.unit_of(c)},
        )
        for c in columns
    ]
    utc = pa.timestamp("ns", tz="UTC")
    fields.append(pa.field(TIME_UTC, utc, metadata={"unit": "ns since 1970 UTC"}))
    return pa.schema(fields, metadata={f"eleg.{k}": v for k, v in metadata.items()})


FLOAT32_MAX = float(np.finfo(np.float32).max)


class OutOfRange(ValueError):
    """A finite signal beyond what float32 keeps: stored, it would read as infinite."""


def write_part(
    directory: Path, index: int, rows: np.ndarray, schema: pa.Schema, start_ns: int
) -> Path:
    """One chunk of rows as part `index` of the samples dataset, renamed into place whole;
    `start_ns`: the run's UTC start, for `time_utc`.
    OutOfRange if a signal exceeds the float32 range (3.4e38): a run that reaches that has
    diverged, and storing it would turn a finite number into an infinite one."""
    by_column = np.ascontiguousarray(rows.T)
    with np.errstate(invalid="ignore"):
        beyond = np.abs(by_column[1:]) > FLOAT32_MAX  # (the time column stays float64)
    if beyond.any():
        c, k = np.unravel_index(int(np.argmax(beyond)), beyond.shape)
        raise OutOfRange(
            f"{schema.names[c + 1]} reached {by_column[c + 1, k]:.3g} at t = {rows[k, 0]:.3f} s, "
            f"beyond what the samples keep (float32, {FLOAT32_MAX:.2g}): the run diverged"
        )
    signals = quantize(by_column[1:], quanta(schema.names[1:-1])[:, None])
    utc = start_ns + np.round(rows[:, 0] * 1e9).astype(np.int64)
    columns = [by_column[0], *signals, utc]
    table = pa.Table.from_arrays(
        [_arrow(c, field.type) for c, field in zip(columns, schema, strict=True)], schema=schema
    )
    path = directory / part_name(index)
    sink = pa.BufferOutputStream()
    # dictionary encoding only costs time on continuous signals; byte-stream-split helps zstd,
    # and zstd's own default level 3 keeps 2 % less than Arrow's 1 in the same time
    pq.write_table(
        table,
        sink,
        compression="zstd",
        compression_level=3,
        use_dictionary=False,
        use_byte_stream_split=True,
        write_page_checksum=True,  # a flipped byte is found when it is read, not analysed
        # min/max of the time columns let readers skip parts (a time window in DuckDB); of a
        # signal they would cost 2 % of the file and 10 % of the writing, and help no query
        write_statistics=[names.TIME, TIME_UTC],
    )
    write_atomic(path, sink.getvalue().to_pybytes())
    return path


def _arrow(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """A contiguous NumPy column as an Arrow array without a copy; `pa.array` would import
    pandas (0.2 s, on the writer thread of every run) to check whether it was given a Series."""
    return pa.Array.from_buffers(type_, len(values), [None, pa.py_buffer(values)])


def read_samples(
    path: Path, columns: list[str] | None = None, expected: list[str] | None = None
) -> "pd.DataFrame":
    """The samples of a run: the parts of a format-2 directory in time order, or a format-1
    file with its columns renamed to today's names."""
    path = Path(path)
    if path.is_dir():
        parts = sorted(path.glob(PART_GLOB))
        if not parts:
            import pandas as pd

            return pd.DataFrame(columns=columns or expected or [names.TIME], dtype=float)
        for k, part in enumerate(parts):  # part-000000, part-000001, …: none missing between
            if part.name != part_name(k):
                raise SamplesCorrupted(f"{path}: {part_name(k)} is missing (found {part.name})")
        tables = [_read_table(p, columns) for p in parts]
        want = expected or tables[0].schema.names
        for part, table in zip(parts, tables, strict=True):
            missing = [c for c in want if c not in table.schema.names]
            if missing:
                raise SamplesCorrupted(f"{part}: {missing_columns(missing)}")
        check_one_run_in_order(parts, tables)
        return pa.concat_tables(tables, promote_options="permissive").to_pandas()
    df = _read_table(path, None).to_pandas().rename(columns=FORMAT_1_RENAMES)
    return df[columns] if columns else df


def check_one_run_in_order(parts: list[Path], tables: list[pa.Table]) -> None:
    """SamplesCorrupted unless every part was written by the same run (its `eleg.started_utc`)
    and time only increases, within and across parts: a duplicated, swapped or reversed part,
    or one copied from another run, would otherwise be analysed as if it were the run."""
    started = (tables[0].schema.metadata or {}).get(b"eleg.started_utc")
    last_t, last_part = -np.inf, None
    for part, table in zip(parts, tables, strict=True):
        if (table.schema.metadata or {}).get(b"eleg.started_utc") != started:
            raise SamplesCorrupted(f"{part}: written by another run than {parts[0].name}")
        if names.TIME not in table.schema.names or not len(table):
            continue
        t = table.column(names.TIME).to_numpy()
        if t[0] <= last_t:
            raise SamplesCorrupted(
                f"{part}: starts at t = {t[0]:.3f} s, not after {last_part} (t = {last_t:.3f} "
                "s): a part is duplicated or out of order"
            )
        if not (np.diff(t) > 0).all():
            raise SamplesCorrupted(f"{part}: t_s does not increase within the part")
        last_t, last_part = float(t[-1]), part.name


def missing_columns(missing: list[str]) -> str:
    """ "column X missing" / "columns X, Y, … and n more missing"."""
    shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
    return f"column{'s' * (len(missing) > 1)} {shown} missing"


class SamplesCorrupted(ElegError):
    """A samples file that cannot be read whole: truncated, or changed after it was written."""

    exit_code = 2


def _read_table(path: Path, columns: list[str] | None) -> pa.Table:
    """One Parquet file, its page checksums verified (files written without them still read)."""
    try:
        table = pq.read_table(path, columns=columns, page_checksum_verification=True)
        table.schema.names  # noqa: B018 - the footer has no checksum: a name may not be UTF-8
        return table
    except (pa.ArrowException, OSError, UnicodeDecodeError) as e:
        raise SamplesCorrupted(f"{path}: unreadable samples ({e})") from None


def table_parquet(df: "pd.DataFrame", metadata: dict[str, str]) -> bytes:
    """A table (analysis results) as Parquet bytes with `eleg.*` key-value metadata and each
    column's unit, where its name ends with one, as field metadata."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    fields = []
    for f in table.schema:
        try:
            fields.append(f.with_metadata({"unit": names.unit_of(f.name)}))
        except ValueError:  # a label, a ratio: no unit
            fields.append(f)
    schema = pa.schema(fields, metadata={f"eleg.{k}": v for k, v in metadata.items()})
    sink = pa.BufferOutputStream()
    table = pa.Table.from_arrays(table.columns, schema=schema)  # (cast drops field metadata)
    pq.write_table(table, sink, compression="zstd", write_page_checksum=True)
    return sink.getvalue().to_pybytes()
