"""Reproducible learning results: named by commit, settings and seed, carrying them, and the
README's tables regenerated from the files (benchmarks/bench_learning.py, bench_ablation.py,
tables.py).

One real (tiny) offset study of two bench_learning runs on the forehand; about 40 s.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_ablation  # noqa: E402
import bench_learning  # noqa: E402
import tables  # noqa: E402

OLD_RESULT = ROOT / "benchmarks" / "results" / "forehand-residual-1a1db27-seed1.json"


def _settings(**kw) -> dict:  # noqa: ANN003
    ns = bench_learning.build_parser().parse_args(
        [x for k, v in kw.items() for x in ("--" + k.replace("_", "-"), str(v))])
    bench_learning.budgets(ns)
    return bench_learning.settings_of(ns)


def test_the_slug_names_only_non_default_settings():
    assert bench_learning.settings_slug(_settings()) == ""
    s = _settings(desired_kl=0.05, residual_scale=0.2)
    assert bench_learning.result_stem("kick", "5a55259", False, s, 0) == \
        "kick-5a55259-kl0.05-rs0.2-seed0"
    # an explicit default is no setting; a dirty tree and a tag show
    s = _settings(num_envs=64, minutes=15, target_reward="per-frame", reward_window=0)
    assert bench_learning.result_stem("forehand", "abc1234", True, s, 2, "-x") == \
        "forehand-abc1234-dirty-w0-per-frame-seed2-x"
    assert bench_learning.settings_slug(_settings(iterations=300, target_shift=0)) == \
        "it300-sh0"
    # every argument that changes a run is a setting (not the output folder, tag or seed)
    names = {a.dest for a in bench_learning.build_parser()._actions} - {"help"}
    assert names - set(bench_learning.SETTINGS) == {"task", "seed", "tag", "out"}


def test_iterations_to_converge():
    def hist(errs: list[float]) -> list[dict]:
        return [{"iteration": i + 1, "target_error_m": e} for i, e in enumerate(errs)]

    # falls to 2 cm, with one excursion above 2 x final at iteration 5
    errs = [0.3, 0.2, 0.1, 0.03, 0.06, 0.035, 0.03] + [0.02] * 13
    assert tables.iterations_to_converge(hist(errs)) == 6
    assert tables.iterations_to_converge(hist([0.3] * 20)) is None  # never under 10 cm
    assert tables.iterations_to_converge([{"iteration": 1}]) is None


def _git_commit() -> str:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                            "skills", "app", "benchmarks"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.strip()
    return commit + ("-dirty" if dirty else "")


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real offset study, 0 and 5 cm, one PPO iteration each (the forehand's preset with
    8 envs and no compile)."""
    out = tmp_path_factory.mktemp("results")
    argv = ["--study", "offset", "--values", "0", "5", "--iterations", "1", "--num-envs", "8",
            "--eval-episodes", "4", "--no-compile", "--out", str(out)]
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_ablation.py"),
                           *argv], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def test_results_carry_commit_seed_and_settings_and_are_named_by_them(study: Path):
    commit = _git_commit()
    slug = "it1-n8-std0.3-h256x128x64-kl0.05-rs0.2-s10x20-ev4"
    for cm in (0, 5):
        path = study / f"forehand-{commit}-{slug}-sh{cm}-seed0.json"
        assert path.exists(), sorted(p.name for p in study.iterdir())
        s = json.loads(path.read_text())["summary"]
        assert f"{s['commit']}{'-dirty' if s.get('dirty') else ''}" == commit
        assert s["seed"] == 0 and s["iterations"] == 1
        assert s["settings"]["target_shift"] == cm and s["settings"]["compile"] is False
        assert s["settings"]["hidden"] == [256, 128, 64]
        assert s["eval_contact_error_mean_m"] is not None and 0 <= s["eval_contact_sr"] <= 1
        assert s["goal_offset_mean"] == pytest.approx(
            [0.01 * cm * x for x in _horizontal()], abs=1e-9)
    summary = json.loads((study / f"offset-ablation-{commit}.json").read_text())
    assert [r["value"] for r in summary["rows"]] == [0.0, 5.0]
    assert (study / f"offset-ablation-{commit}.png").stat().st_size > 0
    # resumable: a second call finds both results and runs nothing
    before = {p.name: p.stat().st_mtime_ns for p in study.glob("forehand-*.json")}
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_ablation.py"),
                           "--study", "offset", "--values", "0", "5", "--iterations", "1",
                           "--num-envs", "8", "--eval-episodes", "4", "--no-compile",
                           "--out", str(study)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("exists, skipped") == 2
    assert {p.name: p.stat().st_mtime_ns for p in study.glob("forehand-*.json")} == before


def _horizontal() -> list[float]:
    """The forehand's horizontal direction of travel at contact (the shift's direction)."""
    from skills.examples.library import get_example

    ex = get_example("example-forehand")
    skill = ex.skill(ex.motion())
    return [float(x) for x in bench_learning.shift_direction(skill)]


def test_the_readme_tables_are_regenerated_from_the_result_files(study: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture):
    results = tmp_path / "results"
    shutil.copytree(study, results)
    shutil.copy(OLD_RESULT, results / OLD_RESULT.name)  # no commit nor seed: skipped
    readme = tmp_path / "README.md"
    readme.write_text("# Studio\n\n<!-- table:offset-ablation -->\nby hand\n"
                      "<!-- /table:offset-ablation -->\n\n<!-- table:learning -->\n"
                      "<!-- /table:learning -->\ntail\n")
    base = ["--results", str(results), "--readme", str(readme)]
    assert tables.main([*base, "--check"]) == 1  # "by hand" is not what the files say
    assert tables.main([*base, "--verbose"]) == 0
    err = capsys.readouterr().err
    assert f"skipped {OLD_RESULT.name}" in err and "no <!-- table:window-ablation" in err
    text = readme.read_text()
    assert "by hand" not in text and text.endswith("<!-- /table:learning -->\ntail\n")
    block = text.split("<!-- table:offset-ablation -->\n")[1].split("<!-- /table")[0]
    lines = block.strip().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:5] == ["task", "commit", "settings", "seed", "offset (cm)"]
    assert {"contact error (cm)", "contact SR", "eval SR", "GSR", "falls",
            "converged at"} <= set(header)
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [r[4] for r in rows] == ["0", "5"] and all(r[0] == "forehand" for r in rows)
    assert all(r[1] == _git_commit() and "sh" not in r[2] for r in rows)
    learning = text.split("<!-- table:learning -->\n")[1].split("<!-- /table")[0]
    assert len(learning.strip().splitlines()) == 2  # header only: no plain learning run
    assert tables.main([*base, "--check"]) == 0
    # a README without markers is left alone
    plain = tmp_path / "PLAIN.md"
    plain.write_text("no tables here\n")
    assert tables.main(["--results", str(results), "--readme", str(plain)]) == 0
    assert plain.read_text() == "no tables here\n"
    # --print writes nothing and prints every table
    capsys.readouterr()
    assert tables.main([*base, "--print"]) == 0
    out = capsys.readouterr().out
    assert all(f"<!-- table:{n} -->" in out for n in tables.TABLES)


def test_an_ablation_needs_a_budget():
    with pytest.raises(SystemExit, match="budget"):
        bench_ablation.main(["--study", "window"])


def test_sample_efficiency_is_the_first_probe_at_sr_08():
    """Env-steps and wall-clock to SR 0.8 come from the evaluation probe, not the training
    curve, and from the first probe that reaches it."""
    history = [{"iteration": 100, "wall_s": 60.0, "success_rate": 0.9,
                "eval/success_rate": 0.5},
               {"iteration": 150, "wall_s": 90.0, "success_rate": 0.95},
               {"iteration": 200, "wall_s": 120.0, "eval/success_rate": 0.81},
               {"iteration": 300, "wall_s": 180.0, "eval/success_rate": 0.9}]
    got = bench_learning.to_success(history, samples_per_iteration=128 * 24)
    assert got == {"to_sr08_iterations": 200, "to_sr08_env_steps": 200 * 128 * 24,
                   "to_sr08_minutes": 2.0}
    assert bench_learning.to_success(history[:2], 3072)["to_sr08_env_steps"] is None
    row = {"summary": got}
    assert tables._to_sr08(row) == "0.6 M / 2.0 min"
    assert tables._to_sr08({"summary": {}}) == "-"


def test_the_learning_rate_floor_share_comes_from_the_history():
    """A run whose adaptive learning rate sat at rsl-rl's 1e-5 floor shows it (the kick's
    cause), one that moved does not."""
    stuck = {"summary": {}, "history": [{"learning_rate": 1e-5}] * 3 + [{"learning_rate": 3e-4}]}
    assert tables._lr_floor(stuck) == "75%"
    assert tables._lr_floor({"summary": {}, "history": [{"learning_rate": 2e-4}]}) == "0%"
    assert tables._lr_floor({"summary": {}, "history": []}) == "-"


def test_the_readme_tables_match_the_committed_result_files():
    """README.md's marked tables are what benchmarks/tables.py makes of benchmarks/results:
    a result added without regenerating them (or a table edited by hand) fails here."""
    assert tables.main(["--check"]) == 0


def _probed(task: str, seed: int, steps: int | None, minutes: float | None) -> dict:
    return {"summary": {"task": task, "commit": "abc1234", "seed": seed, "settings": {},
                        "to_sr08_env_steps": steps, "to_sr08_minutes": minutes,
                        "mean_env_steps_per_s": 10_000.0, "train_minutes": 20.0},
            "history": []}


def test_the_sample_efficiency_table_and_figure_count_only_probed_runs(tmp_path: Path):
    """Per task: the runs that probed, how many reached SR 0.8, the median env-steps to it
    (against DeepMimic's 60 M); a run without probes is not counted, one that never reached
    it is a run with probes that did not."""
    rows = [_probed("kick", 0, 6_000_000, 30.0), _probed("kick", 1, 12_000_000, 50.0),
            _probed("kick", 2, None, None), _probed("g1-throw", 0, None, None),
            {"summary": {"task": "forehand", "commit": "abc1234", "seed": 0, "settings": {}},
             "history": []}]
    table = tables.render("sample-efficiency", rows).splitlines()
    cells = {r.split("|")[1].strip(): [c.strip() for c in r.strip("|").split("|")]
             for r in table[2:]}
    assert set(cells) == {"kick", "g1-throw"}  # the forehand run had no probes
    assert cells["kick"][1:] == ["defaults", "3", "2", "9.0 M (6.0 M)", "40.0 min", "15.0%"]
    assert cells["g1-throw"][2:] == ["1", "0", "not reached", "-", "-"]
    rows[1]["summary"]["settings"] = {"num_envs": 32}  # other settings: a row of their own
    assert len(tables.render("sample-efficiency", rows).splitlines()) == 2 + 3
    png = tables.write_figure(rows, tmp_path / "fig" / "sample-efficiency.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def test_the_best_probe_s_checkpoint_is_kept_and_evaluated(tmp_path: Path):
    """A run keeps the policy of its best probe (the rule of the studio's Best checkpoint)
    and evaluates it as it evaluates the last: a policy's quality swings while PPO goes on."""
    from skills.train.ranking import probe_rank

    argv = ["--task", "forehand", "--iterations", "3", "--num-envs", "8", "--init-std", "0.3",
            "--eval-episodes", "4", "--probe-every", "1", "--probe-episodes", "4",
            "--out", str(tmp_path)]
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_learning.py"),
                           *argv], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (result,) = tmp_path.glob("forehand-*-seed0.json")
    data = json.loads(result.read_text())
    probes = [h for h in data["history"] if "eval/success_rate" in h]
    assert [h["iteration"] for h in probes] == [1, 2, 3]
    want = max(probes, key=lambda h: probe_rank(h, h["iteration"]))["iteration"]
    best = data["summary"]["best_probe"]
    assert best["iteration"] == want
    assert 0.0 <= best["eval_sr"] <= 1.0 and 0.0 <= best["eval_fall_rate"] <= 1.0
    assert best["survival_fraction"] is not None
    assert (tmp_path / (result.stem + "-best.pt")).stat().st_size > 0
