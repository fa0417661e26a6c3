"""virl.demos: generate from Python, read back, resume, filters, frames-only folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import virl
import virl.demos


def _generate(out: Path, **kw: object) -> dict[str, object]:
    args = {
        "embodiments": ["gripper", "longstick"],
        "debris": [1],
        "episodes": 3,
        "valid_fraction": 0.34,
        "size": 32,
        "seed": 4,
    }
    args.update(kw)
    return virl.demos.generate(out, progress=False, **args)  # type: ignore[arg-type]


def test_generate_writes_the_layout_and_videos_replay_in_the_env(tmp_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    m = virl.demos.generate(
        tmp_path,
        embodiments="gripper,longstick",
        debris=[1],
        episodes=3,
        valid_fraction=0.34,
        size=32,
        seed=4,
        progress=lambda d, t: calls.append((d, t)),
    )
    assert m["format"] == "virl-demos-1"
    assert len(m["videos"]) == 6  # type: ignore[arg-type]
    assert calls and calls[-1] == (6, 6)
    assert (tmp_path / "manifest.json").is_file()
    videos = list(virl.demos.load(tmp_path, split="train", embodiments=["GRIPPER"]))
    assert len(videos) == 2
    frames, ann = videos[0]
    assert frames.dtype == np.uint8 and frames.shape[1:] == (32, 32, 3)
    assert ann is not None and len(ann["objects"]) == frames.shape[0]
    # independent of the writer: replay the recorded actions in a gymnasium env
    cfg = ann["env_config"]
    env = gym.make(
        "VIRL-SweepToGoal-1debris",
        embodiment=cfg["embodiment"],
        observation="pixels",
        frame_size=32,
        max_episode_steps=cfg["max_episode_steps"],
    )
    obs, _ = env.reset(seed=ann["env_seed"])
    assert np.array_equal(obs, frames[0])
    for k, a in enumerate(ann["actions"]):
        obs, *_ = env.step(np.asarray(a, dtype=np.float32))
        assert np.array_equal(obs, frames[k + 1]), k
    assert ann["final_eval_score"] == pytest.approx(ann["eval_scores"][-1])


def test_rerun_resumes_and_a_different_spec_is_refused(tmp_path: Path) -> None:
    first = _generate(tmp_path)
    victim = virl.demos.video_dirs(tmp_path, split="train")[0]
    shutil.rmtree(victim)
    again = _generate(tmp_path)
    assert json.dumps(first, sort_keys=True) == json.dumps(again, sort_keys=True)
    assert victim.is_dir(), "the missing video is made again"
    with pytest.raises(virl.InputError, match=r"different|another"):
        _generate(tmp_path, seed=5)


def test_frames_only_folders_load_and_bad_arguments_raise(tmp_path: Path) -> None:
    _generate(tmp_path)
    video = virl.demos.video_dirs(tmp_path, split="train")[0]
    (video / "annotations.json").unlink()
    frames, ann = virl.demos.read_video(video)
    assert ann is None and frames.ndim == 4
    with pytest.raises(virl.InputError, match="no videos"):
        list(virl.demos.load(tmp_path, embodiments=["mediumstick"]))
    with pytest.raises(virl.InputError):
        _generate(tmp_path / "other", embodiments=["robot"])
    with pytest.raises(virl.InputError):
        virl.demos.read_video(tmp_path / "nope")
