"""``virl.rl.watch``: a trained run's policy replayed as a GIF. On the run's own evaluation
layouts it must reproduce the run's last evaluation (the same actor, the same seeds), and it
must name what is wrong with its input."""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torchrl")
pytest.importorskip("omegaconf")
PIL = pytest.importorskip("PIL.Image")

from virl.errors import InputError  # noqa: E402

# TorchRL warns, when its collectors are first imported, about its own weight updaters.
pytestmark = pytest.mark.filterwarnings(
    "ignore:Creating .* which inherits from WeightUpdaterBase:DeprecationWarning"
)

# A tiny run: 2 envs x 4 steps per batch, learning from 48 steps, one evaluation (3 episodes)
# and the checkpoint at its end.
TINY = [
    "env.id=VIRL-SweepToGoal-1debris",
    "env.embodiment=gripper",
    "collector.total_steps=96",
    "collector.init_random_steps=48",
    "collector.num_envs=2",
    "collector.steps_per_batch=4",
    "eval.every=96",
    "eval.episodes=3",
    "checkpoint.every=96",
    "network.hidden_sizes=[16,16]",
    "optim.batch_size=16",
    "logger.tensorboard=false",
    "logger.progress=false",
]


def rows_of(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from virl.rl import load_config, train

    out = tmp_path_factory.mktemp("watch") / "run"
    train(load_config("cpu", TINY), out, progress=False)
    return out


def test_watch_replays_the_runs_last_evaluation_and_writes_the_gif(run: Path, tmp_path: Path) -> None:
    from virl.rl.watch import CAPTION_PX, watch

    res = watch(run, tmp_path / "p.gif", episodes=3, size=32, every=5)
    results = json.loads((run / "results.json").read_text())
    # The run's evaluation layouts and actor: its last evaluation again. Its return is of the env's
    # dense reward, which is this run's learner reward too (env.reward=env), so the episodes'
    # returns must agree to the rounding of the per-step rewards, not just the final scores.
    last = rows_of(run)[-1]
    assert res["final_eval_score_mean"] == pytest.approx(results["final_eval_score"], abs=1e-5)
    returns = [sum(e["reward"]) for e in res["episodes"]]
    assert sum(returns) / 3 == pytest.approx(float(last["eval_return_mean"]), abs=1e-3)
    assert res["layout_seeds"] == [1_000_000, 1_000_001, 1_000_002]
    steps = len(res["episodes"][0]["reward"])
    assert steps > 0 and all(len(e["eval_score"]) == steps for e in res["episodes"])
    assert json.loads((tmp_path / "p.json").read_text()) == res
    if importlib.util.find_spec("matplotlib") is not None:
        assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with PIL.open(tmp_path / "p.gif") as gif:
        # frames 0 (the reset), 5, 10, ..., up to `steps`; episodes side by side, caption under
        assert gif.n_frames == steps // 5 + 1
        assert gif.size == (3 * 32, 32 + CAPTION_PX)


def test_the_command_line_writes_next_to_the_run_and_names_bad_input(run: Path, tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "virl.rl.watch", str(run), "--episodes", "1", "--size", "24", "--every", "9"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (run / "policy.gif").is_file() and (run / "policy.json").is_file()
    assert "1 episodes, final eval_score" in proc.stdout
    bare = [sys.executable, "-m", "virl.rl.watch", str(tmp_path)]
    proc = subprocess.run(bare, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and "no checkpoint here" in proc.stderr and str(tmp_path) in proc.stderr

    from virl.rl.watch import watch

    with pytest.raises(InputError, match="--size"):
        watch(run, tmp_path / "x.gif", size=8)
    with pytest.raises(InputError, match=r"\.gif"):
        watch(run, tmp_path / "x.png")
    assert not (tmp_path / "x.gif").exists() and not (tmp_path / "x.png").exists()
