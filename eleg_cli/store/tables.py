"""Parquet tables of a run: one row per control tick, flat float64 columns named with units."""

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from eleg_cli.store.rundir import write_atomic


def write_samples(
    path: Path, columns: list[str], data: np.ndarray, metadata: dict[str, str]
) -> None:
    """samples.parquet from a (ticks, columns) array; `metadata` goes into the file's schema."""
    by_column = np.ascontiguousarray(data.T)
    table = pa.Table.from_arrays([pa.array(c) for c in by_column], names=columns)
    table = table.replace_schema_metadata({f"eleg.{k}": v for k, v in metadata.items()})
    sink = pa.BufferOutputStream()
    # dictionary encoding only costs time on continuous signals; byte-stream-split helps zstd
    pq.write_table(
        table, sink, compression="zstd", use_dictionary=False, use_byte_stream_split=True
    )
    write_atomic(path, sink.getvalue().to_pybytes())


def read_samples(path: Path) -> pd.DataFrame:
    return pq.read_table(path).to_pandas()
