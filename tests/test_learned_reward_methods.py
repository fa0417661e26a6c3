"""reward="learned": an encoder of every method, pretrained from Python with the same Rust code as
``virl pretrain`` (``virl.jobs``), scores the env's frames as its RewardModel does by hand;
reward="virl" refuses a baseline's folder (and takes either VIRL graph); eval_reward and rollout
run from the wheel."""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import virl
import virl.demos
import virl.jobs
from virl.folder_lock import FolderLock


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    virl.demos.generate(
        out,
        embodiments=["shortstick", "longstick"],
        debris=[1],
        episodes=3,
        valid_fraction=0.34,
        size=32,
        seed=1,
    )
    return out


@pytest.mark.parametrize("method", virl._native.METHODS)
def test_every_method_trains_from_python_and_gives_the_env_its_reward(
    demos: Path, tmp_path: Path, method: str
) -> None:
    out = tmp_path / method
    summary = virl.jobs.pretrain(data=demos, out=out, method=method, preset="tiny", steps=2, eval_every=2)
    assert summary["method"] == method and summary["steps"] == 2
    again = virl.jobs.pretrain(data=demos, out=out, method=method, preset="tiny", steps=3, eval_every=2)
    assert again["resumed_at"] == 2

    model = virl.RewardModel(str(out))
    assert model.method == method
    env = gym.make("VIRL-SweepToGoal-1debris", reward="learned", encoder=str(out), embodiment="shortstick")
    twin = gym.make(
        "VIRL-SweepToGoal-1debris", embodiment="shortstick", frame_size=model.render_size_px, with_boxes=True
    )
    env.reset(seed=5)
    twin.reset(seed=5)
    got, frames, boxes = [], [], []
    for _ in range(3):
        a = np.full(env.action_space.shape, 0.6, dtype=np.float32)
        _, r, _, _, _ = env.step(a)
        _, _, _, _, info = twin.step(a)
        got.append(r)
        frames.append(twin.unwrapped.native.render())  # type: ignore[attr-defined]
        boxes.append(info["object_boxes"])
    np.testing.assert_allclose(got, model.rewards(np.stack(frames), boxes), rtol=1e-5, atol=1e-6)

    if method.startswith("virl"):  # either VIRL graph is a VIRL reward
        gym.make("VIRL-SweepToGoal-1debris", reward="virl", encoder=str(out)).close()
    else:
        with pytest.raises(virl.EncoderError, match=f"{method} encoder, not virl"):
            gym.make("VIRL-SweepToGoal-1debris", reward="virl", encoder=str(out))

    report = virl.jobs.eval_reward(
        encoder=str(out), env={"embodiment": "shortstick", "debris": 1, "partial_progress_layouts": 1}
    )
    assert report["method"] == method and report["partial_progress"]["episodes"] == 2
    roll = virl.jobs.rollout(
        encoder=str(out),
        embodiment="shortstick",
        debris=1,
        variant="standard",
        policy="expert",
        episodes=1,
        seed=0,
    )
    assert roll["method"] == method and roll["per_episode"][0]["steps"] > 0


def test_bad_job_specs_are_input_errors(tmp_path: Path) -> None:
    with pytest.raises(virl.InputError, match="unknown field `stepz`"):
        virl.jobs.pretrain(data=tmp_path, out=tmp_path / "o", method="virl", preset="tiny", stepz=3)
    with pytest.raises(virl.InputError, match="unknown variant `sirl`"):
        virl.jobs.pretrain(data=tmp_path, out=tmp_path / "o", method="sirl", preset="tiny")
    with pytest.raises(virl.EncoderError):
        virl.jobs.eval_reward(encoder=str(tmp_path / "missing"), env={"embodiment": "gripper", "debris": 1})


def test_pretraining_reports_progress_and_refuses_a_folder_being_written(demos: Path, tmp_path: Path) -> None:
    seen: list[tuple[int, int, float, str | None]] = []
    out = tmp_path / "xirl"
    tiny = {"data": demos, "out": out, "method": "xirl", "preset": "tiny"}
    virl.jobs.pretrain(**tiny, steps=3, eval_every=3, progress=lambda *a: seen.append(a))
    steps = [s for s, _total, _loss, line in seen if line is None]
    assert steps == [1, 2, 3] and all(total == 3 for _s, total, _l, line in seen if line is None)
    assert any(line is not None and "loaded" in line for *_, line in seen)
    # The folder's lock is the one Python's FolderLock takes: a run on a held folder is refused.
    with FolderLock(out, "pretraining run"), pytest.raises(virl.BusyError, match=str(os.getpid())):
        virl.jobs.pretrain(**tiny, steps=4, progress=False)
    with (
        FolderLock(demos, "dataset"),
        pytest.raises(virl.BusyError, match="being written by another process"),
    ):
        virl.demos.generate(demos, embodiments=["shortstick", "longstick"], debris=[1], episodes=3,
                            valid_fraction=0.34, size=32, seed=1, progress=False)  # fmt: skip
    # Released: the run goes on.
    assert virl.jobs.pretrain(**tiny, steps=4, progress=False)["steps"] == 4


def test_the_learned_reward_takes_a_device_and_names_a_missing_backend() -> None:
    env = gym.make("VIRL-SweepToGoal-1debris", reward="virl", embodiment="gripper", device="cpu")
    env.reset(seed=0)
    _, reward, *_ = env.step(env.action_space.sample())
    assert np.isfinite(reward)
    env.close()
    # This wheel is built without candle's CUDA backend: asking for it says which feature is missing.
    with pytest.raises(virl.VirlError, match="cuda"):
        virl.RewardModel("builtin:gripper", device="cuda")
    with pytest.raises(virl.VirlError, match="device"):
        virl.RewardModel("builtin:gripper", device="tpu")
