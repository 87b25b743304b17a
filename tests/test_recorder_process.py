"""The out-of-process recorder of hardware runs: what it is sent is written, its consumers'
results come back, and when the loop's process dies without closing it, the child still
finishes the files with every chunk it received."""

import subprocess
import sys
import textwrap
from datetime import UTC, datetime

import numpy as np
import pandas as pd

from eleg_cli import names
from eleg_cli.store.mcap_log import read_messages
from eleg_cli.store.recorder_process import RecorderProcess
from eleg_cli.store.resolution import quanta, quantize

SLOTS = ("ankle", "knee")


def recorder_kwargs(run_path):
    return dict(
        run_path=run_path,
        columns=names.columns(SLOTS, with_truth=False),
        groups=names.signal_groups(SLOTS, with_truth=False),
        started=datetime.now(UTC),
        file_metadata={},
        log_metadata={},
        attachments={},
    )


def rows(n, start=0):
    out = np.random.default_rng(start).random((n, len(names.columns(SLOTS, with_truth=False))))
    out[:, 0] = (start + np.arange(n)) * 1e-3
    return out


def stored(values):
    """What the samples keep of rows: the time in float64, the signals on their quanta in
    float32 (store/resolution.py)."""
    out = values.copy()
    out[:, 1:] = quantize(values[:, 1:], quanta(names.columns(SLOTS, with_truth=False)[1:]))
    return out


def counting_consumers():  # a consumer factory: module-level, so that the child imports it
    seen = []
    return (lambda r: seen.append(len(r)),), lambda: {"rows": sum(seen), "chunks": len(seen)}


def test_chunks_larger_than_a_slot_are_split_and_the_consumers_results_come_back(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    recorder = RecorderProcess(100, rows(1).shape[1], recorder_kwargs(run), counting_consumers)
    sent = [rows(250, 0), rows(30, 250)]
    for chunk in sent:
        recorder.write(chunk)
    recorder.add_events([{"t_s": 0.1, "kind": "segment", "message": "hold"}])
    recorder.close()
    assert recorder.rows_written == 280
    assert recorder.results == {"rows": 280, "chunks": 4}  # 100 + 100 + 50 + 30
    df = pd.read_parquet(run / "samples.parquet").drop(columns="time_utc")
    np.testing.assert_array_equal(df.to_numpy(dtype=float), stored(np.concatenate(sent)))
    assert "/rosout" in {c.topic for _, c, _ in read_messages(run / "log.mcap")}


def test_a_dead_loop_process_leaves_every_received_chunk_written(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    script = textwrap.dedent(
        f"""
        import os, sys
        sys.path.insert(0, {str(__file__.rsplit("/", 1)[0])!r})
        from pathlib import Path
        from test_recorder_process import recorder_kwargs, rows
        from eleg_cli.store.recorder_process import RecorderProcess
        if __name__ == "__main__":
            r = RecorderProcess(2000, rows(1).shape[1], recorder_kwargs(Path({str(run)!r})))
            r.write(rows(2000, 0))
            r.write(rows(500, 2000))
            while len(r.free) < 4:  # until the child has copied both chunks out
                r._take(r.conn.recv())
            os._exit(9)  # no close, no cleanup: as if killed
        """
    )
    done = subprocess.run([sys.executable, "-c", script], timeout=120, capture_output=True)
    assert done.returncode == 9, done.stderr.decode()
    for _ in range(100):  # the child notices the closed pipe and finishes the files
        if (run / "log.mcap").exists() and not list(run.rglob("*.partial")):
            try:
                df = pd.read_parquet(run / "samples.parquet").drop(columns="time_utc")
                if len(df) == 2500:
                    break
            except (OSError, ValueError):
                pass
        subprocess.run(["sleep", "0.1"])
    df = pd.read_parquet(run / "samples.parquet").drop(columns="time_utc")
    assert len(df) == 2500
    expected = stored(np.concatenate([rows(2000, 0), rows(500, 2000)]))
    np.testing.assert_array_equal(df.to_numpy(dtype=float), expected)
    with (run / "log.mcap").open("rb") as f:
        assert f.read()[-8:] == b"\x89MCAP0\r\n"  # finished: the closing magic is there
    assert {c.topic for _, c, _ in read_messages(run / "log.mcap")}


def test_a_signal_beyond_float32_is_refused_not_stored_as_infinite(tmp_path):
    import pytest

    from eleg_cli.store.tables import OutOfRange, samples_schema, write_part

    columns = names.columns(SLOTS, with_truth=False)
    chunk = rows(10)
    chunk[7, columns.index("tau_pb_knee_Nm")] = 1e300
    with pytest.raises(OutOfRange, match=r"tau_pb_knee_Nm reached 1e\+300 at t = 0\.007 s"):
        write_part(tmp_path, 0, chunk, samples_schema(columns, {}), 0)
    assert not list(tmp_path.iterdir())  # nothing written, not even a partial file
