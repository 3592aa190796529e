"""The command line as a user meets it: JSON contracts, and one clear line for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from workbench.cli import main


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "workbench.cli", *args], capture_output=True, text=True, check=False)


def test_expert_classify_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["expert", "classify", "inf", "1.2", "1.0", "1.4", "inf", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["condition"] == 11 and out["theta_m_deg"] == -45
    assert (out["omega_l"], out["omega_r"], out["omega_o"]) == (10.8, 3.9, 7.35)


def test_stability_limits_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stability", "limits", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["dse_critical"] == pytest.approx(7.26)
    assert [r["limit"] for r in out["limits"][:6]] == [1.0, 0.8, 2.0, 9.0, 13.0, 16.0]


def test_config_show_json_with_override(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[expert]\ntrigger_distance_m = 2.0\n")
    assert main(["--config", str(f), "config", "show", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["expert"]["trigger_distance_m"] == 2.0
    assert main(["config", "show", "--json", "--config", str(f)]) == 0
    assert json.loads(capsys.readouterr().out)["expert"]["trigger_distance_m"] == 2.0


def test_sim_run_then_doctor(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.mcap"
    assert (
        main(
            [
                "sim",
                "run",
                "--backend",
                "kinematic",
                "--condition",
                "5",
                "--slope-kind",
                "uphill",
                "--slope",
                "9",
                "--seed",
                "2",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    row = json.loads(capsys.readouterr().out)
    assert row["outcome"] == "success" and row["condition"] == 5
    assert main(["doctor", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and len(rep["topics"]) == 13


def _bad_inputs(tmp_path: Path, sim_run: Path) -> dict[str, list[str]]:
    typo = tmp_path / "typo.toml"
    typo.write_text("[vehicle]\nmas_kg = 3\n")
    notmcap = tmp_path / "notes.mcap"
    notmcap.write_text("these are my notes\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(sim_run.read_bytes()[:20000])
    return {
        "config typo": ["--config", str(typo), "config", "show"],
        "not mcap": ["doctor", str(notmcap)],
        "empty": ["doctor", str(empty)],
        "truncated": ["doctor", str(trunc)],
        "recover not mcap": ["recover", str(notmcap), str(tmp_path / "out.mcap")],
        "missing file": ["doctor", str(tmp_path / "missing.mcap")],
        "bad condition": ["sim", "run", "--condition", "0", "--out", str(tmp_path / "x.mcap")],
        "bad slope": [
            "sim",
            "run",
            "--condition",
            "3",
            "--slope-kind",
            "uphill",
            "--slope",
            "60",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
        "negative seed": ["sim", "run", "--condition", "3", "--seed", "-4", "--out", str(tmp_path / "x.mcap")],
        "unknown preset": ["sim", "run", "--preset", "field-9", "--out", str(tmp_path / "x.mcap")],
        "a preset with a slope": [
            "sim",
            "run",
            "--preset",
            "field-1",
            "--slope",
            "3",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
        "a preset with a ground": [
            "sim",
            "run",
            "--preset",
            "paper-500",
            "--ground",
            "ramp",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
        "roughness on paper-500": [
            "sim",
            "run",
            "--preset",
            "paper-500",
            "--roughness",
            "D",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
        "unknown roughness class": [
            "sim",
            "run",
            "--condition",
            "4",
            "--roughness",
            "F",
            "--out",
            str(tmp_path / "x.mcap"),
        ],
        "unknown sweep preset": ["sim", "sweep", "--preset", "paper-5", "--campaign", str(tmp_path / "camp")],
        "bad limit": ["sim", "sweep", "--preset", "paper-500", "--limit", "0", "--campaign", str(tmp_path / "camp")],
        "bad range": ["expert", "classify", "1", "2", "x", "4", "5"],
        "zero epochs": ["train", "--dataset", str(tmp_path), "--model", "bp", "--epochs", "0"],
        "a folder for a run": ["analyze", "peaks", str(tmp_path)],
        "a folder to view": ["view", str(tmp_path)],
        "a missing config": ["--config", str(tmp_path / "nope.toml"), "config", "show"],
        "a filter that reads a file": [
            "view",
            "--campaign",
            str(tmp_path),
            "--filter",
            "run_id IN (SELECT * FROM read_parquet('/etc/passwd'))",
        ],
    }


def test_bad_input_gives_one_line_and_no_traceback(tmp_path: Path, sim_run: Path) -> None:
    for name, args in _bad_inputs(tmp_path, sim_run).items():
        res = run(*args)
        assert res.returncode != 0, name
        assert "Traceback" not in res.stderr + res.stdout, name
        err_lines = [line for line in (res.stderr + res.stdout).strip().splitlines() if line.strip()]
        assert err_lines, name
        if name != "truncated":
            assert len(err_lines) == 1, (name, err_lines)
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "out.mcap").exists()


def test_every_option_has_help_and_every_command_examples() -> None:
    import argparse  # noqa: PLC0415

    from workbench.cli import build_parser  # noqa: PLC0415

    missing, no_examples = [], []

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        for a in parser._actions:
            if not isinstance(a, argparse._SubParsersAction | argparse._HelpAction) and not a.help:
                missing.append(f"{path} {'/'.join(a.option_strings) or a.dest}")
        for a in subs:
            for name, sub in a.choices.items():
                walk(sub, f"{path} {name}")
        if not subs and path != "workbench" and not (parser.epilog or "").startswith("examples:"):
            no_examples.append(path)

    walk(build_parser(), "workbench")
    assert not missing, missing
    assert not no_examples, no_examples


def test_specific_errors_name_the_flag(tmp_path: Path) -> None:
    res = run("train", "--dataset", str(tmp_path), "--model", "bp", "--epochs", "0")
    assert "--epochs" in res.stderr and "at least 1" in res.stderr
    (tmp_path / "runs").mkdir()
    res = run("view", str(tmp_path))
    assert f"--campaign {tmp_path}" in res.stderr


def test_demo_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--out", str(tmp_path / "demo"), "--quick"]) == 0
    out = capsys.readouterr().out
    assert "26/26 files sound" in out and "23/23 simulated runs succeeded" in out
    assert (tmp_path / "demo" / "field" / "reports" / "report" / "report.html").exists()
    assert (tmp_path / "demo" / "physics" / "datasets" / "demo" / "info.json").exists()
    for part, n in (("physics", 15), ("field", 6), ("kinematic", 5)):
        assert (tmp_path / "demo" / part / "catalog.parquet").exists()
        assert len(list((tmp_path / "demo" / part / "runs").glob("*.mcap"))) == n
    # 6/7: three models trained and compared; 7/7: one recording per field twin and the sweep
    assert "Attention-LSTM" in out and "Ridge (window)" in out and "test ARE %" in out
    models = sorted(p.name for p in (tmp_path / "demo" / "physics" / "models").iterdir())
    assert models == ["demo-pooled-attention_lstm-s0", "demo-pooled-lstm-s0", "demo-pooled-ridge-s0"]
    recs = sorted(p.name for p in (tmp_path / "demo" / "recordings").glob("*.rrd"))
    assert recs == ["field-1-sim-vs-rig.rrd", "field-2-sim-vs-rig.rrd", "field-3-sim-vs-rig.rrd", "physics-sweep.rrd"]
    assert "open one with: rerun " in out


def test_the_command_reference_is_current() -> None:
    from workbench.cli import reference  # noqa: PLC0415

    have = (Path(__file__).resolve().parents[2] / "docs" / "cli.md").read_text()
    made = f"made with Python {sys.version_info.major}.{sys.version_info.minor},"
    if made not in have:
        pytest.skip("docs/cli.md was made with another Python, whose argparse wraps help otherwise")
    want = reference()
    assert have == want, "docs/cli.md is stale: python -m workbench.cli --reference > docs/cli.md"


def test_the_rules_hold_for_a_script_too(tmp_path: Path, sim_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """What the CLI refuses, the API refuses (a script never meets the CLI), and an error about
    one parameter names it in the API and shows the flag in the CLI."""
    from analysis.dataset import export  # noqa: PLC0415
    from sims.replay import TwinError, write_twin  # noqa: PLC0415
    from workbench.core.config import Config  # noqa: PLC0415
    from workbench.core.doctor import recover  # noqa: PLC0415
    from workbench.core.errors import LogFileError, WorkbenchError  # noqa: PLC0415
    from workbench.core.store import StoreError  # noqa: PLC0415
    from workbench.model.closed_loop import evaluate  # noqa: PLC0415

    with pytest.raises(LogFileError, match="must not be the input"):
        recover(sim_run, sim_run)
    with pytest.raises(TwinError, match="must not overwrite the run it replays"):
        write_twin(sim_run, Config(), sim_run)
    with pytest.raises(StoreError, match=r"written through its local copy: 'with catalog.staged\(URI\) as DIR'"):
        export("s3://bucket/camp", "ds")
    with pytest.raises(WorkbenchError) as err:
        evaluate(tmp_path / "no-model", again=True)
    assert err.value.param == "again" and str(err.value).startswith("again:")
    code = main(["evaluate", "closed-loop", "--model", str(tmp_path), "--preset", "paper-500", "--again"])
    assert code == 2
    assert "error: --again: only goes with the test set" in capsys.readouterr().err
