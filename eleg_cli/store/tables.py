"""Samples as Parquet: one part file per chunk of rows, flat float64 columns named with units."""

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from eleg_cli import names
from eleg_cli.store.layout import PART_GLOB, part_name, write_atomic

# format 1 → 2: the ESB torque columns were renamed so that each name says what it is
FORMAT_1_RENAMES = {f"tau_esb_{j}_Nm": names.tau_esb_total(j) for j in names.JOINTS} | {
    f"tau_esb_{e}_on_{j}_Nm": names.tau_esb_on(e, j) for e in names.ESB_SLOTS for j in names.JOINTS
}


def samples_schema(columns: list[str], metadata: dict[str, str]) -> pa.Schema:
    """float64 columns (with their unit as field metadata) and the run's key-value metadata."""
    fields = [pa.field(c, pa.float64(), metadata={"unit": names.unit_of(c)}) for c in columns]
    return pa.schema(fields, metadata={f"eleg.{k}": v for k, v in metadata.items()})


def write_part(directory: Path, index: int, rows: np.ndarray, schema: pa.Schema) -> Path:
    """One chunk of rows as part `index` of the samples dataset, renamed into place whole."""
    by_column = np.ascontiguousarray(rows.T)
    table = pa.Table.from_arrays([pa.array(c) for c in by_column], schema=schema)
    path = directory / part_name(index)
    sink = pa.BufferOutputStream()
    # dictionary encoding only costs time on continuous signals; byte-stream-split helps zstd
    pq.write_table(
        table, sink, compression="zstd", use_dictionary=False, use_byte_stream_split=True
    )
    write_atomic(path, sink.getvalue().to_pybytes())
    return path


def read_samples(path: Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The samples of a run: the parts of a format-2 directory in time order, or a format-1
    file with its columns renamed to today's names."""
    path = Path(path)
    if path.is_dir():
        parts = sorted(path.glob(PART_GLOB))
        if not parts:
            return pd.DataFrame(columns=columns or [names.TIME], dtype=float)
        table = pa.concat_tables(pq.read_table(p, columns=columns) for p in parts)
        return table.to_pandas()
    df = pq.read_table(path).to_pandas().rename(columns=FORMAT_1_RENAMES)
    return df[columns] if columns else df
