"""The benchmark runner (``virl-bench``): the grid's expansion, and a ``smoke`` grid run for
real: killed mid-way and re-run without redoing finished stages, a failing stage that does not
stop the others, and the same numbers on a local Ray instance as on the local pool."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("torchrl")
pytest.importorskip("omegaconf")

from safetensors.numpy import load_file

from virl.bench.cli import only
from virl.bench.grid import expand, load_grid
from virl.errors import ConfigError

# A task whose pretraining cannot find its videos (no 5-debris demos): its stage fails for real.
BROKEN = """
tasks:
  broken:
    train: {dataset: standard, debris: [5]}
    eval: {dataset: standard, debris: 3, variant: standard}
    env: {id: VIRL-SweepToGoal-3debris, kwargs: {}}
    embodiments: [gripper]
    missed_detection_p: [0.0]
"""
GRID = ["--tasks", "extrapolation-2to3", "--methods", "xirl,graphirl-any", "--embodiments", "gripper"]


def test_a_final_score_cell_says_the_spread_the_seed_count_and_the_share_of_the_env_reward() -> None:
    from virl.bench.report import final_cell

    # mean 0.2, population std 0.1, two seeds; 0.2 of the env reward's mean 0.8 is 25%
    assert final_cell([0.1, 0.3], [0.7, 0.9], reference=False) == "0.20 ± 0.10, n=2 (25% of env)"
    assert final_cell([0.5], [1.0], reference=False) == "0.50 (50% of env)"
    assert final_cell([0.9, 1.0], [0.9, 1.0], reference=True) == "0.95 ± 0.05, n=2"
    assert final_cell([0.3], [], reference=False) == "0.30"
    assert final_cell([], [1.0], reference=False) == ""


def test_a_quality_cell_tells_not_applicable_left_out_and_not_run_apart() -> None:
    from virl.bench.report import quality_cell

    rows = [
        {"applicable": True, "spearman_reward_time": 0.8, "partial_progress_tau": 0.5},
        {"applicable": True, "spearman_reward_time": 0.6, "partial_progress_tau": 0.7},
    ]
    assert quality_cell(rows, in_task=True) == "0.70 ± 0.10 / 0.60 ± 0.10"
    assert quality_cell([{**rows[0], "applicable": False}], in_task=True) == "n/a"
    assert quality_cell([], in_task=True) == ""
    assert quality_cell([], in_task=False) == "—"


def test_a_row_keeps_its_colour_on_panels_that_lack_other_rows_and_its_label_says_the_seed_range() -> None:
    from virl.bench.report import row_styles

    run = [[5000.0, 0.1], [10000.0, 0.2]]
    curves = {
        "long_stick": {"virl": [run] * 3, "xirl": [run] * 3, "env": [run] * 3},
        # the second panel lacks xirl and has fewer virl seeds; a run without evaluations is no line
        "medium_stick": {"virl": [run] * 2, "env": [run] * 3, "tcn": [[]]},
    }
    styles = row_styles(curves)
    # one entry per row over both panels, references last, each with its own colour
    assert list(styles) == ["virl", "xirl", "env"]
    assert sorted(i for i, _ in styles.values()) == [0, 1, 2]
    assert styles["virl"][1] == "virl (n=2-3)"
    assert styles["xirl"][1] == "xirl (n=3)"
    assert styles["env"][1] == "env reward (dense) (n=3)"


def test_final_scores_say_not_applicable_only_where_the_method_cannot_take_the_count(tmp_path: Path) -> None:
    from virl.bench.report import write_report

    def cell(method: str, stages: dict[str, str]) -> dict[str, object]:
        return {"task": "extrapolation-2to3", "method": method, "embodiment": "gripper", "seed": 0,
                "missed_detection_p": 0.0, "stages": stages}  # fmt: skip

    results = {
        "quality/graphirl": {"applicable": False},  # 2-debris training, 3-debris videos
        "quality/xirl": {"applicable": True, "spearman_reward_time": 0.5},  # run for quality only
        "quality/tcn": {"applicable": True, "spearman_reward_time": 0.4},
        "sac/tcn": {"final_eval_score": 0.25, "env_steps": 96, "curve": [[96, 0.25]]},
    }
    for sid, r in results.items():
        (tmp_path / sid).mkdir(parents=True)
        (tmp_path / sid / "result.json").write_text(json.dumps(r))
    cells = [
        cell("graphirl", {"quality": "quality/graphirl"}),
        cell("xirl", {"quality": "quality/xirl"}),
        cell("tcn", {"quality": "quality/tcn", "sac": "sac/tcn"}),
    ]
    (tmp_path / "grid.json").write_text(json.dumps({"cells": cells, "stages": {}, "budgets": ["smoke"]}))
    write_report(tmp_path)
    with (tmp_path / "report" / "final_scores.csv").open(newline="") as f:
        finals = {r["method"]: r["final_eval_score"] for r in csv.DictReader(f)}
    assert finals == {"graphirl": "n/a", "tcn": "0.25"}


def test_expansion_shares_stages_and_marks_fixed_count_methods() -> None:
    grid = load_grid()
    plan = expand(
        grid,
        budget="smoke",
        tasks=["extrapolation-2to3", "missed-detection", "domain-shift"],
        methods=["virl", "graphirl"],
        embodiments=["gripper"],
        seeds=2,
    )
    kinds = [s.kind for s in plan.stages]
    # Datasets: standard (train and Task I eval) and domain_shift (Task III eval).
    assert kinds.count("demos") == 2
    # Pretraining: (2->3 shared by the ablation, 3 for Task III) x 2 methods x 2 seeds.
    assert kinds.count("pretrain") == 2 * 2 * 2
    # Quality: per (task, p): 2->3 p0, ablation p .1 .3 .5, Task III p0 -> 5 x 2 methods x 2 seeds.
    assert kinds.count("quality") == 5 * 2 * 2
    ids = [s.id for s in plan.stages]
    assert len(ids) == len(set(ids))
    # Every dependency comes before its stage.
    seen: set[str] = set()
    for s in plan.stages:
        assert all(d in seen for d in s.deps), s.id
        seen.add(s.id)
    # GraphIRL's fixed count: no SAC from 2-debris training on 3 debris, but on Task III (3 -> 3).
    by_task = {(c.task, c.method, c.seed, c.missed_detection_p): c.stages for c in plan.cells}
    assert "sac" not in by_task[("extrapolation-2to3", "graphirl", 0, 0.0)]
    assert "sac" in by_task[("extrapolation-2to3", "virl", 0, 0.0)]
    assert "sac" in by_task[("domain-shift", "graphirl", 0, 0.0)]
    # The same config hashes the same; a changed budget key changes every stage it reaches.
    again = expand(
        grid, budget="smoke", tasks=["extrapolation-2to3"], methods=["virl"], embodiments=["gripper"]
    )
    changed = expand(
        load_grid(overrides=["budgets.smoke.pretrain.steps=3"]),
        budget="smoke",
        tasks=["extrapolation-2to3"],
        methods=["virl"],
        embodiments=["gripper"],
    )
    a = {s.id for s in again.stages}
    b = {s.id for s in changed.stages}
    assert {i for i in a if i.startswith("demos/")} == {i for i in b if i.startswith("demos/")}
    assert {i for i in a if i.startswith("pretrain/")}.isdisjoint(b)
    assert {i for i in a if "/env-" in i} == {i for i in b if "/env-" in i}  # references untouched
    # Embodiments as the simulator spells them; the long stick is not in Task II.
    spelled = expand(
        grid, budget="smoke", tasks=["same-shape"], methods=["xirl"], embodiments=["LongStick", "gripper"]
    )
    assert {c.embodiment for c in spelled.cells} == {"gripper"}
    with pytest.raises(ConfigError, match="unknown embodiments"):
        expand(grid, budget="smoke", embodiments=["octopus"])
    # --only quality: the reward-quality stages and what they need, no SAC.
    q = only(plan, ["quality"])
    assert {s.kind for s in q.stages} == {"demos", "pretrain", "quality"}
    assert all("sac" not in c.stages and "random" not in c.stages for c in q.cells)
    assert len(q.stages) == len([s for s in plan.stages if s.kind in ("demos", "pretrain", "quality")])
    with pytest.raises(ConfigError, match="unknown stage kinds"):
        only(plan, ["train"])
    with pytest.raises(ConfigError, match="unknown tasks"):
        expand(grid, budget="smoke", tasks=["nope"])
    with pytest.raises(ConfigError, match="unknown budget"):
        expand(grid, budget="huge")


def bench(out: Path, *extra: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "virl.bench", "run", *GRID, "--budget", "smoke", "--out", str(out), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def results(out: Path) -> dict[str, dict]:
    return {str(p.parent.relative_to(out)): json.loads(p.read_text()) for p in out.glob("*/*/result.json")}


def numbers(out: Path) -> dict[str, object]:
    """What must not depend on the executor: the encoders' weights, the reward-quality numbers,
    every SAC curve and the random policy's score."""
    got: dict[str, object] = {}
    for sid, r in results(out).items():
        kind = sid.split("/")[0]
        if kind == "pretrain":
            # The tensors (the file's metadata names the data folder, which differs).
            tensors = load_file(out / sid / "encoder" / "encoder.safetensors")
            got[sid] = {k: v.tobytes() for k, v in sorted(tensors.items())}
        elif kind == "quality":
            got[sid] = [
                r.get(k) for k in ("applicable", "spearman_reward_time", "kendall_tau", "partial_progress")
            ]
        elif kind == "sac":
            got[sid] = r["curve"]
        elif kind == "random":
            got[sid] = r["eval_score_mean"]
    return got


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke grid plus a broken task on the local pool, killed once mid-way, then finished."""
    out = tmp_path_factory.mktemp("bench") / "local"
    cfg = out.parent / "broken.yaml"
    cfg.write_text(BROKEN)
    cmd = [
        sys.executable, "-m", "virl.bench", "run", *GRID, "--tasks", "extrapolation-2to3,broken",
        "--budget", "smoke", "--out", str(out), "--config", str(cfg), "--jobs", "2", "--no-progress",
    ]  # fmt: skip
    first_log = out.parent / "first-run.log"
    with first_log.open("w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=log, start_new_session=True)
        deadline = time.monotonic() + 300
        # Kill the whole process group once some stages are done and others are not.
        while time.monotonic() < deadline and len(list(out.glob("pretrain/*/result.json"))) < 1:
            assert proc.poll() is None, first_log.read_text()[-3000:]
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/*/result.json")}
    assert before, "nothing finished before the kill"
    # Re-run: finishes, skipping what was done; the broken task's stage fails, the rest goes on.
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 1, done.stderr[-3000:]
    for p, mtime in before.items():
        assert p.stat().st_mtime_ns == mtime, f"{p} was redone"
    return out


def test_killed_grid_resumes_and_a_failure_stops_nothing_else(local_run: Path) -> None:
    out = local_run
    log = (out / "bench.log").read_text()
    failed = [line for line in log.splitlines() if "FAILED" in line]
    assert failed and all("broken" not in line or "pretrain/" in line for line in failed), log[-2000:]
    assert "skipped" in log
    broken = list(out.glob("pretrain/*/failed.json"))
    assert len(broken) == 2, broken  # xirl and graphirl-any on the broken task
    assert all("-d5-" in str(p) for p in broken)
    # Everything of the real task is done: 1 dataset, 2 pretrain, 2 quality, 2 + 2 SAC, 1 random.
    kinds = [sid.split("/")[0] for sid in results(out)]
    assert kinds.count("demos") == 1 and kinds.count("pretrain") == 2 and kinds.count("quality") == 2
    assert kinds.count("sac") == 4 and kinds.count("random") == 1
    # Each stage folder holds the config it is named by.
    for sid in results(out):
        cfg = json.loads((out / sid / "stage.json").read_text())
        assert cfg["kind"] == sid.split("/")[0]
    # The report: CSVs, a figure in the paper's layout, the summary.
    report = out / "report"
    for name in ("curves.csv", "final_scores.csv", "reward_quality.csv", "reward_quality.md", "summary.md"):
        assert (report / name).is_file(), name
    assert (report / "extrapolation-2to3.png").is_file()
    summary = (report / "summary.md").read_text()
    assert "| xirl |" in summary and "| env |" in summary and "| random |" in summary
    # A third run has nothing left to do but the broken stage, which it retries.
    again = bench(out, "--tasks", "extrapolation-2to3", "--no-progress")
    assert again.returncode == 0, again.stderr[-3000:]
    assert '"done_now": 0' in again.stdout


def test_sigterm_to_the_runner_stops_its_workers(tmp_path: Path) -> None:
    out = tmp_path / "term"
    cmd = [
        sys.executable, "-m", "virl.bench", "run", "--tasks", "extrapolation-2to3", "--methods", "xirl",
        "--embodiments", "gripper", "--budget", "smoke", "--out", str(out), "--jobs", "2", "--no-progress",
    ]  # fmt: skip
    with (tmp_path / "run.log").open("w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=log, start_new_session=True)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not list(out.glob("pretrain/*/log.txt")):
            assert proc.poll() is None, (tmp_path / "run.log").read_text()[-3000:]
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGTERM)  # the runner only, as `kill PID` does
        assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    # No worker is left running in the runner's process group.
    deadline = time.monotonic() + 30
    while True:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "a worker outlived the runner"
        time.sleep(0.1)
    # The stopped stage is not done; the next run finishes the grid.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert again.returncode == 0, again.stderr[-3000:]
    assert all((d / "result.json").is_file() for d in out.glob("pretrain/*"))


def test_ray_gives_the_same_numbers_as_the_local_pool(local_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    proc = bench(out, "--executor", "ray", "--jobs", "2", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    ray_numbers = numbers(out)
    local = numbers(local_run)
    assert ray_numbers and set(ray_numbers) <= set(local)
    for sid, value in ray_numbers.items():
        assert value == local[sid], sid


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "virl.bench", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)


def test_collected_results_report_alike_and_rebuild_what_a_pending_stage_needs(
    local_run: Path, tmp_path: Path
) -> None:
    dest = tmp_path / "collected"
    grid = json.loads((local_run / "grid.json").read_text())
    done = results(local_run)
    # A SAC stage of a learned reward: it needs a pretraining, which needs the demos.
    target = next(
        sid for sid in sorted(done) if sid.startswith("sac/") and any(
            d.startswith("pretrain/") for d in grid["stages"][sid]["deps"]
        )
    )  # fmt: skip
    # dest holds that stage unfinished (a run that stopped): it is moved aside, not lost.
    (dest / target).mkdir(parents=True)
    (dest / target / "partial.txt").write_text("unfinished work")

    assert "no grid.json" in cli("collect", str(tmp_path / "nothing"), "--into", str(dest)).stderr
    (tmp_path / "a-file").write_text("")
    assert "not a folder" in cli("collect", str(local_run), "--into", str(tmp_path / "a-file")).stderr
    got = cli("collect", str(local_run), "--into", str(dest), "--results-only")
    assert got.returncode == 0, got.stderr[-3000:]
    summary = json.loads(got.stdout.strip().splitlines()[-1])
    assert summary["copied"] == len(done) and summary["already_done"] == 0
    aside = list((dest / target).parent.glob(f"{(dest / target).name}.unfinished-*"))
    assert len(aside) == 1 and (aside[0] / "partial.txt").read_text() == "unfinished work"
    # Only the files the report reads, and the marker.
    files = {str(p.relative_to(dest / sid)) for sid in done for p in (dest / sid).rglob("*") if p.is_file()}
    assert files <= {"stage.json", "result.json", "run/metrics.csv", "results_only.json"}, files
    assert not list(dest.glob("pretrain/*/encoder"))
    # Collecting again copies nothing.
    again = json.loads(cli("collect", str(local_run), "--into", str(dest)).stdout.strip().splitlines()[-1])
    assert again["copied"] == 0 and again["already_done"] == len(done)

    # The report of the collected folder has the same numbers as the original's.
    assert cli("report", str(dest)).returncode == 0
    assert cli("report", str(local_run)).returncode == 0
    for name in ("curves.csv", "final_scores.csv", "reward_quality.csv", "reward_quality.md"):
        assert (dest / "report" / name).read_text() == (local_run / "report" / name).read_text(), name

    # The SAC stage did not finish here: its pretraining and the demos have results only, so the
    # run rebuilds them first; the rebuilt encoder and the SAC curve equal the original's.
    import shutil

    shutil.rmtree(dest / target)
    dry = bench(dest, "--dry-run")
    assert dry.returncode == 0, dry.stderr[-3000:]
    rebuilt = [line.split()[1] for line in dry.stdout.splitlines() if line.startswith("rebuild")]
    assert any(r.startswith("pretrain/") for r in rebuilt) and any(r.startswith("demos/") for r in rebuilt)
    proc = bench(dest, "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f'"done_now": {len(rebuilt) + 1}' in proc.stdout, proc.stdout
    assert json.loads((dest / target / "result.json").read_text())["curve"] == done[target]["curve"]
    for sid in rebuilt:
        assert (dest / sid / "result.collected.json").is_file()
        assert not (dest / sid / "results_only.json").exists()
        if sid.startswith("pretrain/"):
            new = load_file(dest / sid / "encoder" / "encoder.safetensors")
            old = load_file(local_run / sid / "encoder" / "encoder.safetensors")
            assert {k: v.tobytes() for k, v in new.items()} == {k: v.tobytes() for k, v in old.items()}


def test_the_cpu_grid_still_names_the_stages_kept_in_the_repository() -> None:
    # examples/bench/cpu-stages holds the cpu grid's finished stages (long stick held out). A key
    # added to the SAC config since then must leave their hashes alone at the value that
    # computes what they did (store.HASH_NEUTRAL_SAC_KEYS), or a rerun would redo hours of work.
    kept = Path(__file__).resolve().parents[1] / "examples" / "bench" / "cpu-stages"
    tasks = ["extrapolation-2to3", "extrapolation-1to3"]
    plan = expand(load_grid(), budget="cpu", tasks=tasks, embodiments=["long_stick"], seeds=3)
    sac = [s for s in plan.stages if s.kind == "sac"]
    assert len(sac) >= 30
    missing = [s.id for s in plan.stages if not (kept / s.id / "result.json").is_file()]
    assert missing == []
    # Compiling the update is another computation: another folder.
    compiled = expand(
        load_grid(overrides=["budgets.cpu.sac.overrides.optim.compile=true"]),
        budget="cpu",
        tasks=tasks,
        embodiments=["long_stick"],
        seeds=3,
    )
    assert {s.id for s in compiled.stages if s.kind == "sac"}.isdisjoint(s.id for s in sac)
    assert {s.id for s in compiled.stages if s.kind == "pretrain"} == {
        s.id for s in plan.stages if s.kind == "pretrain"
    }
