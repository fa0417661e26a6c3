"""Tiny-budget smoke test of ``examples/sac/train_sac.py``: a run writes its logs, results and
checkpoint, ``--resume`` continues it, and the same seed gives the same numbers."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

pytest.importorskip("torchrl")
pytest.importorskip("yaml")
pytest.importorskip("omegaconf")

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "sac" / "train_sac.py"
# 2 envs x 4 steps per batch; learning starts at 96 steps, one eval at 192.
TINY = [
    "--preset", "cpu",
    "--env-id", "VIRL-SweepToGoal-1debris",
    "--embodiment", "gripper",
    "--seed", "0",
    "--num-envs", "2",
    "--init-random-steps", "96",
    "--eval-every", "192",
    "--eval-episodes", "3",
    "--checkpoint-every", "96",
    "--hidden", "32,32",
    "--batch-size", "32",
    "--no-progress",
    "collector.steps_per_batch=4",
]  # fmt: skip


def train(out: Path, total_steps: int, *extra: str) -> dict:
    cmd = [sys.executable, str(SCRIPT), *TINY, "--total-steps", str(total_steps), "--out", str(out), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "results.json").read_text())


def rows(out: Path) -> list[dict[str, str]]:
    with (out / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_sac_smoke_resume_and_seed(tmp_path: Path) -> None:
    a = tmp_path / "a"
    res = train(a, 192)
    for name in ("metrics.csv", "results.json", "checkpoint.pt", "config.yaml"):
        assert (a / name).is_file(), name
    assert res["env_steps"] == 192 and res["updates"] > 0
    # What computed it is recorded.
    assert res["versions"]["virl"] == version("virl") and res["versions"]["torch"] == version("torch")
    assert 0.0 <= res["final_eval_score"] <= 1.0
    first = rows(a)
    assert [int(r["env_steps"]) for r in first] == [192]
    assert first[0]["loss_qvalue"] != ""

    # Without --resume an existing run is refused; with it, the run goes on from its checkpoint.
    refused = subprocess.run(
        [sys.executable, str(SCRIPT), *TINY, "--total-steps", "384", "--out", str(a)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert refused.returncode != 0 and "--resume" in refused.stderr
    parts = res["time_split_s"]["collect_parts_s"]
    # the env's reward: no learned reward's frames or model; the simulator within collecting
    assert parts["reward_render_s"] == 0.0 and parts["reward_model_s"] == 0.0
    assert 0.0 < parts["env_step_s"] <= res["time_split_s"]["collect_s"] + 0.006
    res = train(a, 384, "--resume")
    assert res["env_steps"] == 384
    # a resume adds its process's timers to the checkpoint's
    assert res["time_split_s"]["collect_parts_s"]["env_step_s"] > parts["env_step_s"]
    assert [int(r["env_steps"]) for r in rows(a)] == [192, 384]
    assert rows(a)[0] == first[0]

    # Same seed, same numbers (1 thread, CPU).
    b = tmp_path / "b"
    train(b, 192)
    drop = ("wall_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows(b)] == [
        {k: v for k, v in r.items() if k not in drop} for r in first
    ]


def test_learned_reward_run_random_baseline_and_plot(tmp_path: Path) -> None:
    # The learned reward reaches SAC (results record it); the eval env keeps the env's reward.
    out = tmp_path / "virl"
    res = train(out, 96, "--reward", "virl", "--encoder", "builtin:gripper", "--eval-every", "96")
    assert res["reward"] == "virl" and res["env_steps"] == 96
    split = res["time_split_s"]
    parts = split["collect_parts_s"]
    assert parts["reward_render_s"] > 0.0 and parts["reward_model_s"] > 0.0
    # the parts are within collecting (collect_s rounded to 0.01 s, the parts to 0.1 ms)
    named = parts["env_step_s"] + parts["reward_render_s"] + parts["reward_model_s"]
    assert named <= split["collect_s"] + 0.006
    assert parts["other_s"] == pytest.approx(max(split["collect_s"] - named, 0.0), abs=0.006)
    assert 0.0 <= res["final_eval_score"] <= 1.0
    here = SCRIPT.parent
    rnd = tmp_path / "random.json"
    proc = subprocess.run(
        [sys.executable, str(here / "random_baseline.py"), "--env-id", "VIRL-SweepToGoal-1debris",
         "--episodes", "4", "--out", str(rnd)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert 0.0 <= json.loads(rnd.read_text())["eval_score_mean"] <= 1.0
    png = tmp_path / "curve.png"

    def plot_runs(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, str(here / "plot_runs.py"), *args, "--out", str(png)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)

    proc = plot_runs("--run", f"virl={out}", "--random", str(rnd))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| virl | 1 | 96 |" in proc.stdout

    def stopped_run(name: str, evals: str) -> Path:
        """A run stopped before its end: a metrics.csv and no results.json."""
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.csv").write_text("env_steps,wall_s,eval_score_mean\n" + evals)
        return tmp_path / name

    # A stopped run is plotted from its metrics.csv.
    stopped = stopped_run("stopped", "48,3.0,0.25\n96,6.0,0.5\n")
    proc = plot_runs("--run", f"stopped={stopped}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| stopped | 1 | 96 | 0.500 +- 0.000 | 0.500 | 0.1 | 16 |" in proc.stdout
    # Runs that stopped at different points say so in the env steps column.
    early = stopped_run("early", "48,3.0,0.25\n")
    proc = plot_runs("--run", f"mixed={stopped},{early}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| mixed | 2 | 48-96 | 0.375 +- 0.125 |" in proc.stdout
    # The results kept in the repository are runs too: the gripper's env-reward reference, whose
    # final scores are 0.82667 / 0.6 / 0.96 (mean 0.796, population std 0.149).
    kept = [str(here / "results" / f"env-gripper-3debris-cpu-ln-seed{s}.json") for s in range(3)]
    proc = plot_runs("--run", "env=" + ",".join(kept))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| env | 3 | 200000 | 0.796 +- 0.149 | 0.858 |" in proc.stdout
    proc = plot_runs("--run", f"x={tmp_path / 'nope.json'}")
    assert proc.returncode != 0 and "nope.json: no such results file" in proc.stderr
    pytest.importorskip("matplotlib")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_config_composes_presets_and_overrides_and_names_unknown_keys() -> None:
    from virl.errors import ConfigError
    from virl.rl.config import load_config, presets

    assert {"cpu", "paper"} <= set(presets())
    cpu = load_config("cpu")
    paper = load_config("paper")
    assert cpu["preset"] == "cpu" and paper["preset"] == "paper"
    # The preset overrides the base; untouched keys keep the base's value.
    assert cpu["network"]["hidden_sizes"] == [128, 128] and paper["network"]["hidden_sizes"] == [1024, 1024]
    assert cpu["optim"]["gamma"] == paper["optim"]["gamma"] == 0.99
    assert cpu["network"]["critic_norm"] == "layer_norm" and paper["network"]["critic_norm"] is None
    overrides = ["optim.tau=0.02", "network.hidden_sizes=[64,64]", "env.kwargs.variant=same_shape"]
    cfg = load_config("cpu", overrides)
    assert cfg["optim"]["tau"] == 0.02 and cfg["network"]["hidden_sizes"] == [64, 64]
    assert cfg["env"]["kwargs"] == {"variant": "same_shape"}  # a free-form mapping takes new keys
    with pytest.raises(ConfigError, match=r"optim\.taux"):
        load_config("cpu", ["optim.taux=0.02"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_config("cpu", ["optim.tau"])
    with pytest.raises(ConfigError, match="unknown SAC preset 'gpu'"):
        load_config("gpu")


# Importing TorchRL's collectors warns about its own deprecated classes.
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_the_torch_device_is_checked_before_a_run_starts() -> None:
    import torch

    from virl.errors import ConfigError
    from virl.rl.factories import torch_device

    assert torch_device({"device": "cpu"}) == torch.device("cpu")
    assert torch_device({}) == torch.device("cpu")
    with pytest.raises(ConfigError, match="device"):
        torch_device({"device": "tpu-ish"})
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA device"):
            torch_device({"device": "cuda"})


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_virl_rl_train_stays_the_function_once_the_loop_is_imported() -> None:
    import inspect

    import virl.rl
    import virl.rl.loop

    assert inspect.isfunction(virl.rl.train) and inspect.isfunction(virl.rl.loop.train)
