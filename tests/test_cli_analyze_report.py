"""`eleg analyze` and `eleg report` end to end on short real runs, and their bad input."""

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from eleg_cli.cli.main import cli


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    runs = {}
    for name in ("sea", "mono", "bi"):
        res = invoke("simulate", "--config", name, "--duration", "6", "--out", out, "--json")
        assert res.exit_code == 0, res.output
        runs[name] = Path(json.loads(res.output)["run_dir"])
    return runs


def test_analyze_tables_match_the_runs_summaries(short_runs):
    res = invoke("analyze", *short_runs.values(), "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["baseline"] == "sea"
    sea_summary = json.loads((short_runs["sea"] / "summary.json").read_text())
    for name, path in short_runs.items():
        summary = json.loads((path / "summary.json").read_text())
        energy = out["runs"][name]["energy"]
        assert energy["energy_consumed_J"] == pytest.approx(summary["energy_consumed_J"])
        expected = 1 - summary["energy_consumed_J"] / sea_summary["energy_consumed_J"]
        assert out["runs"][name]["reduction"]["energy_consumed_J"] == pytest.approx(expected)
        for row in out["runs"][name]["energy_balance"]:
            assert abs(row["closing_error_J"]) < 1e-6
        table = pd.read_parquet(path / "analysis" / "energy.parquet")
        assert table["energy_consumed_J"].iloc[0] == pytest.approx(summary["energy_consumed_J"])
        assert (path / "analysis" / "torques.parquet").is_file()
        assert (path / "analysis" / "power_averages_5s.parquet").is_file()
    flows = out["runs"]["bi"]["power_flows"]
    bi_tendon = next(f for f in flows if f["joints"] == "ankle-knee")
    assert bi_tendon["moved_J"] >= 0
    assert (short_runs["bi"] / "analysis" / "power_flow_series.parquet").is_file()


def test_analyze_prints_the_comparison(short_runs):
    res = invoke("analyze", *short_runs.values())
    assert res.exit_code == 0, res.output
    assert "reductions against sea" in res.output and "knee SEA" in res.output


def test_report_contains_every_figure(short_runs, tmp_path):
    res = invoke("report", *short_runs.values(), "--out", tmp_path / "report")
    assert res.exit_code == 0, res.output
    page = (tmp_path / "report" / "report.html").read_text()
    stems = [
        "profile",
        "tracking",
        "torques",
        "power",
        "cumulative_energy",
        "pretension",
        "tendon_work_bi_ankle",
    ]
    figures = tmp_path / "report" / "figures"
    for stem in stems:
        assert f"id='{stem}'" in page
        for ext in ("png", "svg", "pdf"):
            assert (figures / f"{stem}.{ext}").stat().st_size > 1000
    assert page.count("data:image/png;base64,") == len(stems)
    assert "consumed [J]" in page  # the energy table
    assert "knee peak" in page  # the SEA torque table
    # print-ready: 300 dpi at two columns (7.2 in), SVG text kept as text
    from PIL import Image

    with Image.open(figures / "torques.png") as png:
        assert png.size[0] == round(7.2 * 300)
    svg = (figures / "torques.svg").read_text()
    assert "biarticulated" in svg and "<text" in svg
    assert "(a)" in svg and "(i)" in svg  # lettered panels
    again = invoke("report", *short_runs.values(), "--out", tmp_path / "report")
    assert again.exit_code == 2 and "never overwrites" in again.output


def test_report_never_writes_into_a_directory_that_has_files(short_runs, tmp_path):
    out = tmp_path / "mine"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "tracking.png").write_bytes(b"my own figure")
    res = invoke("report", short_runs["sea"], "--out", out)
    assert res.exit_code == 2 and "not an empty directory" in res.output
    assert (out / "figures" / "tracking.png").read_bytes() == b"my own figure"


def test_report_only_reads_its_runs_even_read_only_ones_and_escapes_them(tmp_path):
    """Found by the property suite: report wrote each run's analysis/ tables, outside --out.
    What a run says reaches the page escaped: a name edited into metadata.json by hand (the
    command line refuses it at the door)."""
    name = "bi'><img src=x onerror=alert(1)>"
    res = invoke("simulate", "--config", "bi", "--set", f'name="{name}"', "--out", tmp_path)
    assert res.exit_code == 2 and "expected a plain name" in res.output
    res = invoke("simulate", "--config", "bi", "--duration", "2", "--out", tmp_path, "--json")
    run = Path(json.loads(res.output)["run_dir"])
    meta = json.loads((run / "metadata.json").read_text())
    (run / "metadata.json").write_text(json.dumps({**meta, "name": name}))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    for p in [run, *run.rglob("*")]:
        p.chmod(0o555 if p.is_dir() else 0o444)
    try:
        res = invoke("report", run, "--out", tmp_path / "report")
    finally:
        for p in [run, *run.rglob("*")]:
            p.chmod(0o755 if p.is_dir() else 0o644)
    assert res.exit_code == 0, res.output
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    assert not (run / "analysis").exists()
    page = (tmp_path / "report" / "report.html").read_text()
    assert "onerror=alert(1)>" not in page and "<img src=x" not in page


def test_report_of_an_optimize_run_draws_its_landscapes(tmp_path):
    res = invoke(
        "optimize",
        "--config",
        "mono",
        "--set",
        "optimize.grid_step_rad=0.1",
        "--out",
        tmp_path / "runs",
        "--json",
    )
    run_dir = Path(json.loads(res.output)["run_dir"])
    res = invoke("report", run_dir, "--out", tmp_path / "report")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "report" / "figures" / f"landscapes_{run_dir.name}.png").is_file()


def test_an_incomplete_run_is_analysed_and_says_so(short_runs, tmp_path):
    failed = tmp_path / "failed"
    shutil.copytree(short_runs["sea"], failed)
    meta = json.loads((failed / "metadata.json").read_text())
    meta.update(status="failed", failure_reason="t = 1.000 s: knee angle left its limits")
    (failed / "metadata.json").write_text(json.dumps(meta))
    res = invoke("analyze", failed)
    assert res.exit_code == 0, res.output
    assert "is failed" in res.output and "knee angle" in res.output and "only what it" in res.output
    res = invoke("analyze", failed, "--json")
    assert "knee angle" in json.loads(res.output)["runs"]["sea"]["incomplete"]
    res = invoke("analyze", short_runs["sea"], "--json")
    assert json.loads(res.output)["runs"]["sea"]["incomplete"] is None


@pytest.mark.parametrize("status", [7, "done", None, ["completed"]])
@pytest.mark.parametrize("command", ["analyze", "report"])
def test_a_run_whose_status_is_none_of_the_formats_is_refused(
    short_runs, tmp_path, command, status
):
    run = tmp_path / "run"
    shutil.copytree(short_runs["sea"], run)
    meta = json.loads((run / "metadata.json").read_text())
    (run / "metadata.json").write_text(json.dumps({**meta, "status": status}))
    res = invoke(command, run, *(["--out", tmp_path / "report"] if command == "report" else []))
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert "metadata.json: status: expected one of running, completed, failed, aborted" in lines[0]
    assert not (tmp_path / "report").exists()


@pytest.mark.parametrize("version, words", [(99, "newer eleg"), ("one", "expected an integer")])
def test_a_run_of_an_unknown_format_is_refused(short_runs, tmp_path, version, words):
    run = tmp_path / "run"
    shutil.copytree(short_runs["sea"], run)
    meta = json.loads((run / "metadata.json").read_text())
    (run / "metadata.json").write_text(json.dumps({**meta, "format_version": version}))
    res = invoke("analyze", run)
    assert res.exit_code == 2 and words in res.output and "metadata.json" in res.output


@pytest.mark.parametrize("window", [("120", "80"), ("nan", "120"), ("80", "inf")])
def test_a_bad_squat_window_is_refused(short_runs, window):
    res = invoke("analyze", short_runs["sea"], "--squat-window", *window)
    assert res.exit_code == 2 and "expected finite START < END" in res.output


def test_bad_runs_are_refused_with_a_reason(short_runs, tmp_path):
    res = invoke("analyze", tmp_path)
    assert res.exit_code == 2 and "not a run directory" in res.output
    stand = Path(__file__).parent / "data" / "stand.toml"
    other = invoke(
        "simulate", "--config", "sea", "--profile", stand, "--out", tmp_path / "o", "--json"
    )
    res = invoke("analyze", short_runs["sea"], json.loads(other.output)["run_dir"])
    assert res.exit_code == 2 and "different profiles" in res.output
    shorter = invoke(
        "simulate", "--config", "sea", "--duration", "2", "--out", tmp_path / "o", "--json"
    )
    res = invoke("analyze", short_runs["sea"], json.loads(shorter.output)["run_dir"])
    assert res.exit_code == 2 and "same duration" in res.output
    res = invoke("report", tmp_path / "nothing-here", "--out", tmp_path / "r")
    assert res.exit_code == 2 and "not a run directory" in res.output
    res = invoke("analyze", short_runs["sea"], f"{short_runs['sea']}/.")
    assert res.exit_code == 2 and "is given twice" in res.output


def rewrite_part(run, change):
    """Rewrite the first samples part of `run` with `change(table) -> table` (as a careless
    tool or a bad disk would), keeping everything else."""
    import pyarrow.parquet as pq

    part = sorted((run / "samples.parquet").glob("part-*.parquet"))[0]
    pq.write_table(change(pq.read_table(part)), part)


def test_a_run_missing_a_power_column_is_refused_not_underestimated(short_runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(short_runs["mono"], run)
    rewrite_part(run, lambda t: t.drop(["power_pb_knee_W"]))
    for command in ("analyze", "report"):
        extra = ["--out", tmp_path / "r"] if command == "report" else []
        res = invoke(command, run, *extra)
        assert res.exit_code == 2, res.output
        assert "power_pb_knee_W missing" in res.output and "samples.parquet" in res.output


def test_a_completed_run_with_non_finite_samples_is_refused(short_runs, tmp_path):
    import numpy as np
    import pyarrow as pa

    run = tmp_path / "run"
    shutil.copytree(short_runs["mono"], run)

    def poison(table):
        column = table.column("power_esb_knee_W").to_numpy().copy()
        column[1234] = np.nan
        i = table.schema.get_field_index("power_esb_knee_W")
        return table.set_column(i, "power_esb_knee_W", pa.array(column))

    rewrite_part(run, poison)
    res = invoke("analyze", run)
    assert res.exit_code == 2 and "non-finite values in power_esb_knee_W" in res.output
    assert "t = 1.234 s" in res.output


def test_a_byte_flipped_samples_page_is_found(short_runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(short_runs["mono"], run)
    part = sorted((run / "samples.parquet").glob("part-*.parquet"))[0]
    data = bytearray(part.read_bytes())
    data[len(data) // 3] ^= 0x5A  # inside a data page, far from the footer
    part.write_bytes(bytes(data))
    res = invoke("analyze", run)
    assert res.exit_code == 2, res.output
    assert part.name in res.output and "unreadable samples" in res.output
    assert "Traceback" not in res.output


def test_a_column_name_that_is_no_longer_utf8_is_an_error_not_a_traceback(short_runs, tmp_path):
    """The footer has no checksum: the property suite found a flipped byte in a column's name
    there (`thetad_m\xdfknee_radps`) crashing pyarrow's schema."""
    run = tmp_path / "run"
    shutil.copytree(short_runs["mono"], run)
    part = sorted((run / "samples.parquet").glob("part-*.parquet"))[0]
    data = bytearray(part.read_bytes())
    data[data.find(b"thetad_m_knee_radps") + 8] ^= 0x80
    part.write_bytes(bytes(data))
    res = invoke("analyze", run)
    assert res.exit_code == 2, res.output
    assert part.name in res.output and "unreadable samples" in res.output


def test_a_log_chunk_that_fails_its_crc_is_an_error_not_a_shorter_log(short_runs, tmp_path):
    import io

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from eleg_cli.store.mcap_log import LogCorrupted, read_messages

    log = tmp_path / "log.mcap"
    data = bytearray((short_runs["mono"] / "log.mcap").read_bytes())
    chunk = next(
        r
        for r in StreamReader(io.BytesIO(bytes(data)), emit_chunks=True).records
        if isinstance(r, Chunk)
    )
    data[bytes(data).find(chunk.data[:64]) + 1000] ^= 0x01  # inside its compressed records
    log.write_bytes(bytes(data))
    with pytest.raises(LogCorrupted, match="log.mcap"):
        sum(1 for _ in read_messages(log))


def test_a_report_says_where_its_numbers_come_from_and_a_single_run_stands_alone(tmp_path):
    """Provenance (runs, versions, revision, dates, commands, config differences); one run
    alone has no 'reductions' against itself; two runs of one config are compared as such."""
    runs = []
    for gain in ("3e-7", "1e-6"):
        result = CliRunner().invoke(
            cli,
            [
                "simulate",
                "--config",
                "mono",
                "--duration",
                "1",
                "--set",
                f"control.pretension.gain={gain}",
                "--json",
                "--out",
                str(tmp_path / "runs"),
            ],
        )
        assert result.exit_code == 0, result.output
        runs.append(json.loads(result.output)["run_dir"])
    alone = CliRunner().invoke(cli, ["report", runs[0], "--out", str(tmp_path / "one")])
    assert alone.exit_code == 0, alone.output
    page = (tmp_path / "one" / "report.html").read_text()
    assert "Reductions against" not in page and "reduction of" not in page
    assert "mono alone" in page and "Provenance" in page and runs[0] in page
    meta = json.loads((Path(runs[0]) / "metadata.json").read_text())
    assert meta["git_revision"] in page and meta["started_utc"] in page
    both = CliRunner().invoke(cli, ["report", *runs, "--out", str(tmp_path / "two")])
    assert both.exit_code == 0, both.output
    page = (tmp_path / "two" / "report.html").read_text()
    assert "Reductions against" in page and "Comparison of two mono runs" in page
    diff = page[page.index("configs differ") :]
    assert "control.pretension.gain" in diff and "3e-07" in diff and "1e-06" in diff
    assert "n/a" in page and ">None<" not in page  # the squat mean of a 1 s run


def test_analysis_tables_carry_provenance_and_units(short_runs):
    import pyarrow.parquet as pq

    res = invoke("analyze", short_runs["sea"], short_runs["bi"])
    assert res.exit_code == 0, res.output
    schema = pq.read_schema(short_runs["bi"] / "analysis" / "energy.parquet")
    kv = {k.decode(): v.decode() for k, v in schema.metadata.items()}
    assert kv["eleg.run"] == str(short_runs["bi"]) and kv["eleg.baseline"] == "sea"
    assert kv["eleg.git_revision"] and kv["eleg.eleg_version"] and kv["eleg.run_started_utc"]
    assert 'name = "bi"' in kv["eleg.config.toml"]
    assert schema.field("energy_consumed_J").metadata == {b"unit": b"J"}
    torques = pq.read_schema(short_runs["bi"] / "analysis" / "torques.parquet")
    assert torques.field("pb_peak_Nm").metadata == {b"unit": b"N m"}
    assert torques.field("joint").metadata is None  # a label has no unit
