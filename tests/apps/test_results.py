"""The results pipeline: documents made from specs, a check that fails on a stale one, the sample
rig logs as a result (reproducible, fingerprinted), the demo's self-consistency check."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from workbench import results
from workbench.core.config import Config

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def tree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A results folder of its own: one spec, its JSON, a README with a results block."""
    res = tmp_path / "docs" / "results"
    specs = res / "specs"
    specs.mkdir(parents=True)
    (specs / "demo-doc.toml").write_text('title = "t"\n[[step]]\nname = "s"\nrun = "config show --json"\n')
    (specs / "demo-doc.md").write_text(
        "# A document\n\n{{ steps.s.count }} runs, {{ steps.s.share:.2f }} share.\n\n{{ steps.s.rows | table }}\n"
    )
    (specs / "README.md").write_text("The count: {{ demo-doc.steps.s.count }} (docs/results/demo-doc.md).\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{results.README_BEGIN}\nold\n{results.README_END}\n")
    for name, value in (("RESULTS", res), ("SPECS", specs), ("README", readme)):
        monkeypatch.setattr(results, name, value)
    monkeypatch.setattr(results, "_sample_logs_problem", lambda: None)
    fp = results.fingerprint(Config())
    meta = {"commit": "abc", "fingerprint": fp, "date": "2026-12-22", "machine": "m", "wall_s": 61.0}
    meta["steps"] = [{"step": "s", "command": "config show --json", "wall_s": 1.0}]
    data = {"name": "demo-doc", "meta": meta, "steps": {"s": {"count": 1234, "share": 0.5, "rows": [{"a": 1}]}}}
    (res / "demo-doc.json").write_text(json.dumps(data))
    return tmp_path


def test_a_rendered_document_is_current_and_a_stale_one_fails(tree: Path) -> None:
    res = tree / "docs" / "results"
    results.render()
    doc = (res / "demo-doc.md").read_text()
    assert "1,234 runs, 0.50 share." in doc and "| a |" in doc and "wall time 1 min 1 s" in doc
    assert "The count: 1,234" in (tree / "README.md").read_text()
    rep = results.check()
    assert rep.ok, rep.problems
    assert rep.current == [str(res / "demo-doc.md")]

    # made with another fingerprint: fails, and says what to do
    data = json.loads((res / "demo-doc.json").read_text())
    data["meta"]["fingerprint"] = "0" * 16
    (res / "demo-doc.json").write_text(json.dumps(data))
    results.render(["demo-doc"])
    rep = results.check()
    assert not rep.ok
    assert any("today's is" in p.problem and "results run demo-doc" in p.problem for p in rep.problems)

    # marked historical: passes (the README block may not quote it, though)
    old = (res / "demo-doc.md").read_text().split("\n", 1)[1]
    (res / "demo-doc.md").write_text("<!-- results: historical (another simulator) -->\n" + old)
    rep = results.check()
    assert [p.document for p in rep.problems] == ["README.md"]
    assert "not current" in rep.problems[0].problem
    # rendering every document leaves a historical one as it is; naming it renders it
    marked = (res / "demo-doc.md").read_text()
    results.render()
    assert (res / "demo-doc.md").read_text() == marked
    results.render(["demo-doc"])
    assert "<!-- results: current demo-doc" in (res / "demo-doc.md").read_text()


def test_another_fingerprint_with_the_same_behaviour_stays_current(tree: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    res = tree / "docs" / "results"
    eq = res / "equivalence.json"
    monkeypatch.setattr(results, "EQUIVALENCE", eq)
    data = json.loads((res / "demo-doc.json").read_text())
    today = data["meta"]["fingerprint"]
    data["meta"]["fingerprint"] = "1" * 16  # made by yesterday's code
    (res / "demo-doc.json").write_text(json.dumps(data))
    results.render()

    from workbench.behaviour import canon_id  # noqa: PLC0415

    def record(*pairs: tuple[str, str], canon: str = canon_id()) -> None:
        entries = [{"fingerprint": f, "digest": d, "canon": canon} for f, d in pairs]
        eq.write_text(json.dumps({"canon": canon, "entries": entries}))

    record(("1" * 16, "aaaa"))  # only yesterday's recorded: stale
    assert not results.check().ok
    record(("1" * 16, "aaaa"), (today, "bbbb"))  # both, different runs: stale
    assert not results.check().ok
    record(("1" * 16, "aaaa"), (today, "aaaa"))  # both, the same runs: current, with a note saying why
    rep = results.check()
    assert rep.ok, rep.problems
    assert any("runs the same" in n.problem and "aaaa" in n.problem for n in rep.notes)
    record(("1" * 16, "aaaa"), (today, "aaaa"), canon="another list of runs")  # not comparable: stale
    assert not results.check().ok
    eq.write_text("{not json")
    with pytest.raises(results.ResultsError, match="equivalence"):
        results.check()


def test_the_recorded_behaviour_digest_is_what_todays_simulator_does() -> None:
    """docs/results/equivalence.json cannot claim what the code does not do: today's fingerprint,
    where it is recorded, has the digest today's runs give."""
    import workbench  # noqa: PLC0415
    from workbench.behaviour import behaviour_digest  # noqa: PLC0415

    assert workbench.simd_pinned(), "numpy was loaded before workbench pinned its kernels (workbench/__init__.py)"
    known = results.equivalences()
    today = results.fingerprint(Config())
    if today not in known:
        pytest.skip("today's simulator fingerprint is not recorded (no document relies on its equivalence)")
    assert behaviour_digest(2).digest == known[today]


def test_a_hand_edited_document_or_readme_block_fails(tree: Path) -> None:
    res = tree / "docs" / "results"
    results.render()
    doc = res / "demo-doc.md"
    doc.write_text(doc.read_text().replace("1,234 runs", "1,235 runs"))
    rep = results.check()
    assert [p.document for p in rep.problems] == [str(doc)]
    assert any("differs from what its JSON renders" in p.problem for p in rep.problems)
    results.render()
    readme = tree / "README.md"
    readme.write_text(readme.read_text().replace("1,234", "1,300"))
    assert any(p.document == "README.md" for p in results.check().problems)
    (res / "loose.md").write_text("# no header\n")
    assert any("no '<!-- results" in p.problem for p in results.check().problems)


def test_a_gathered_document_is_current_only_while_every_document_it_quotes_is(tree: Path) -> None:
    """A template with no spec (``specs/NAME.md`` alone) gathers other documents' numbers; it is
    rendered with them, fails when hand-edited or when one it quotes is no longer current, and
    cannot be run."""
    res, specs = tree / "docs" / "results", tree / "docs" / "results" / "specs"
    (specs / "summary.md").write_text(
        "# All of it\n\n{{ demo-doc.steps.s.rows[0][a] }} and {{ demo-doc.steps.s.count }}.\n"
    )
    results.render()
    doc = res / "summary.md"
    text = doc.read_text()
    assert text.startswith("<!-- results: gathered summary from=demo-doc -->") and "1 and 1,234." in text
    assert "`demo-doc.md` (commit abc" in text
    rep = results.check()
    assert rep.ok, rep.problems
    assert str(doc) in rep.current
    (specs / "README.md").write_text(
        "{{ demo-doc.steps.s.count }} (docs/results/demo-doc.md, docs/results/summary.md)\n"
    )
    results.render()
    assert results.check().ok, results.check().problems  # the README may point at a gathered document
    doc.write_text(text.replace("1,234", "1,235"))
    assert any(p.document == str(doc) and "differs" in p.problem for p in results.check().problems)
    results.render()
    quoted = res / "demo-doc.md"
    quoted.write_text("<!-- results: historical (another simulator) -->\n" + quoted.read_text().split("\n", 1)[1])
    problems = [p for p in results.check().problems if p.document == str(doc)]
    assert problems and "demo-doc.md, which is not current" in problems[0].problem
    with pytest.raises(results.ResultsError, match="gathered from other documents"):
        results.load_spec("summary")
    (specs / "summary.md").write_text("# x\n\n{{ not-made.steps.s.count }}\n")
    with pytest.raises(results.ResultsError, match="not-made, which has no JSON"):
        results.render(["summary"])


def test_the_closed_loop_documents_score_the_same_expert_on_the_test_set() -> None:
    """closed-loop.md puts every model beside one expert row: each test-set document scored the
    expert on the same scenes with the same simulator, so every one of them has the same row."""
    docs = sorted((ROOT / "docs" / "results").glob("closed-loop-test*.json"))
    rows = {p.stem: [json.loads(p.read_text())[k]["table"][1] for k in ("paper", "hard")] for p in docs}
    assert len(rows) >= 3, rows
    first = next(iter(rows.values()))
    assert all(r[0]["driver"] == "expert" for r in rows.values())
    assert all(r == first for r in rows.values()), rows


def test_the_fingerprint_follows_the_simulator_config() -> None:
    base = results.fingerprint(Config())
    from workbench.core.config import config_from_dict  # noqa: PLC0415

    assert results.fingerprint(config_from_dict({"soil": {"cohesion_pa": 1.0}})) != base
    assert results.fingerprint(config_from_dict({"analysis": {"derivative_window_s": 0.08}})) == base
    assert results.fingerprint(Config()) == base


def test_the_sample_logs_are_what_their_script_makes_today(tmp_path: Path) -> None:
    subprocess.run(
        [sys.executable, str(ROOT / "sample_logs" / "make_sample_logs.py"), "--out", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert made, "the script wrote nothing"
    for rel in made:
        if rel == Path("fingerprint.json"):
            continue  # which code made them: today's, or one that runs the same (below)
        want = hashlib.sha256((ROOT / "sample_logs" / rel).read_bytes()).hexdigest()
        assert hashlib.sha256((tmp_path / rel).read_bytes()).hexdigest() == want, rel
    kept = json.loads((ROOT / "sample_logs" / "fingerprint.json").read_text())["fingerprint"]
    today = json.loads((tmp_path / "fingerprint.json").read_text())["fingerprint"]
    assert kept == today or results.same_behaviour(kept, today), (kept, today)


def test_the_demo_self_consistency_check_agrees_on_every_preset(tmp_path: Path) -> None:
    from ingest.runner import ingest  # noqa: PLC0415
    from workbench.demo import SAMPLE_LOGS, self_consistency  # noqa: PLC0415

    shutil.copytree(SAMPLE_LOGS, tmp_path / "logs")
    rows = ingest([str(tmp_path / "logs")], tmp_path / "camp", progress=False)
    rig = {r.run_id.removesuffix("-rig"): r.path for r in rows if r.status == "ingested"}
    assert sorted(rig) == ["field-1", "field-2", "field-3"]
    checks = self_consistency(rig, tmp_path / "twins", Config())
    for c in checks:
        assert c.agrees, c.row()
        # the nominal twin (Table IV soil) is further off: the check would see a soil change
        assert (
            c.nominal_heading_max_error_deg is not None
            and c.nominal_heading_max_error_deg > 2 * c.heading_max_error_deg
        )


def test_inputs_absent_here_are_a_note_not_a_failure(tree: Path) -> None:
    specs = tree / "docs" / "results" / "specs"
    toml = specs / "demo-doc.toml"
    toml.write_text('inputs = ["no/such/field-log.bag"]\n' + toml.read_text())
    results.render()
    rep = results.check()
    assert rep.ok, rep.problems
    assert any("not here" in n.problem for n in rep.notes)


def test_a_spec_with_its_own_code_stays_current_only_while_that_code_is_the_same(
    tree: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A document whose spec names more code (its analyses) keeps the simulator's fingerprint and
    its code's digest: a simulator change that runs the same keeps it current while its own code
    is as it was; an edit of that code makes it stale."""
    res = tree / "docs" / "results"
    code = tree / "analysis_code.py"
    code.write_text("X = 1\n")
    monkeypatch.setattr(results, "ROOT", tree)
    spec = res / "specs" / "demo-doc.toml"
    spec.write_text('title = "t"\ncode = ["analysis_code.py"]\n' + spec.read_text().split("\n", 1)[1])
    loaded = results.load_spec("demo-doc")
    data = json.loads((res / "demo-doc.json").read_text())
    data["meta"].update(
        fingerprint="2" * 16, simulator="1" * 16, code=results.code_digest(loaded)
    )  # yesterday's simulator, this code
    (res / "demo-doc.json").write_text(json.dumps(data))
    results.render()
    assert "simulator=1111111111111111 code=" in (res / "demo-doc.md").read_text().split("\n", 1)[0]
    eq = res / "equivalence.json"
    monkeypatch.setattr(results, "EQUIVALENCE", eq)
    from workbench.behaviour import canon_id  # noqa: PLC0415

    entries = [
        {"fingerprint": f, "digest": "aaaa", "canon": canon_id()} for f in ("1" * 16, results.fingerprint(Config()))
    ]
    eq.write_text(json.dumps({"canon": canon_id(), "entries": entries}))
    rep = results.check()
    assert rep.ok, rep.problems
    assert any("runs the same" in n.problem for n in rep.notes)
    code.write_text("X = 2\n")  # its own code changed: stale
    rep = results.check()
    assert not rep.ok and "today's is" in rep.problems[0].problem
