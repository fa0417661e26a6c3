"""virl.jobs.fit_reward (the code of ``virl fit-reward``): the goal refitted on an encoder's own
training videos is the goal pretraining fitted (embedded there by the training graph, here by the
inference engine); the log form's scale is the mean of ln(1 + d) over the first frames' squared
distances d, read back from the squared form's rewards; bad requests fail with a clear error and
write nothing."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import virl
import virl.demos
import virl.jobs


@pytest.fixture(scope="module")
def encoder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("fit")
    demos = root / "demos"
    virl.demos.generate(
        demos,
        embodiments=["shortstick", "longstick"],
        debris=[1, 2],
        episodes=3,
        valid_fraction=0.34,
        size=32,
        seed=2,
    )
    out = root / "enc"
    virl.jobs.pretrain(
        data=demos, out=out, method="virl", preset="tiny", steps=2, eval_every=2, progress=False
    )
    return demos, out


def reward_file(folder: Path) -> dict:
    return json.loads((folder / "reward.json").read_text())


def first_frame_rewards(encoder: Path, demos: Path) -> list[float]:
    """eval_reward's reward of each training video's first frame."""
    report = virl.jobs.eval_reward(
        encoder=str(encoder),
        data=demos,
        splits=["train"],
        debris=[1, 2],
        embodiments=["shortstick", "longstick"],
    )
    return [v["first_reward"] for v in report["per_video"]]


def test_refitting_the_squared_form_on_the_training_videos_gives_the_pretrained_goal(
    encoder: tuple[Path, Path], tmp_path: Path
) -> None:
    demos, enc = encoder
    report = virl.jobs.fit_reward(encoder=str(enc), form="squared", out=tmp_path / "sq")
    before, after = reward_file(enc), reward_file(tmp_path / "sq")
    # Defaults: the videos the encoder records it was trained on (train split, both embodiments,
    # debris 1 and 2: 2 per group).
    assert report["data"] == str(demos) and report["videos"] == before["trained_on"]["videos"] == 8
    assert after["form"] == "squared" and after["trained_on"] == before["trained_on"]
    np.testing.assert_allclose(after["goal"], before["goal"], rtol=1e-5, atol=1e-6)
    assert after["scale"] == pytest.approx(before["scale"], rel=1e-5)
    assert report["mean_first_reward"] == pytest.approx(-1.0, abs=1e-6)  # s is the first frames' mean
    # The encoder itself is copied: the same embeddings.
    frame = np.zeros((1, 32, 32, 3), np.uint8)
    frame[0, 4:12, 4:12] = 200
    boxes = [{"class": ["agent"], "bbox_xyxy_px": np.array([[4.0, 4.0, 12.0, 12.0]], np.float32)}]
    np.testing.assert_array_equal(
        virl.RewardModel(str(tmp_path / "sq")).embed(frame, boxes),
        virl.RewardModel(str(enc)).embed(frame, boxes),
    )


def test_the_log_form_scale_is_the_mean_log_of_the_first_frames_distances(
    encoder: tuple[Path, Path], tmp_path: Path
) -> None:
    demos, enc = encoder
    virl.jobs.fit_reward(encoder=str(enc), form="squared", out=tmp_path / "sq")
    log = virl.jobs.fit_reward(encoder=str(enc), form="log_squared", out=tmp_path / "log", data=demos)
    sq = reward_file(tmp_path / "sq")
    # d of each training video's first frame, from the squared reward r = -d / s.
    d = [-r * sq["scale"] for r in first_frame_rewards(tmp_path / "sq", demos)]
    assert len(d) == 8
    expected = sum(math.log1p(x) for x in d) / len(d)
    assert log["form"] == "log_squared" and log["previous"]["form"] == "squared"
    assert log["scale"] == pytest.approx(expected, rel=1e-5)
    assert reward_file(tmp_path / "log")["goal"] == sq["goal"]  # the goal does not depend on the form
    # The log form's rewards are -ln(1 + d) / s: the first frames average -1 again.
    got = first_frame_rewards(tmp_path / "log", demos)
    np.testing.assert_allclose(got, [-math.log1p(x) / expected for x in d], rtol=1e-4)


def test_a_subset_of_the_videos_moves_the_goal(encoder: tuple[Path, Path], tmp_path: Path) -> None:
    _, enc = encoder
    report = virl.jobs.fit_reward(
        encoder=str(enc), form="squared", out=tmp_path / "one", embodiments=["longstick"], debris=[2]
    )
    assert report["videos"] == 2 and report["embodiments"] == ["longstick"] and report["debris"] == [2]
    assert report["goal_shift_l2"] > 0.0


def test_bad_requests_fail_clearly_and_keep_what_is_there(encoder: tuple[Path, Path], tmp_path: Path) -> None:
    demos, enc = encoder
    # An out folder that already holds an encoder (here: the encoder's own) is refused, untouched.
    before = (enc / "reward.json").read_bytes()
    with pytest.raises(virl.InputError, match="already holds an encoder"):
        virl.jobs.fit_reward(encoder=str(enc), form="log_squared", out=enc)
    assert (enc / "reward.json").read_bytes() == before
    with pytest.raises(virl.InputError, match="`cubed`, expected `squared` or `log_squared`"):
        virl.jobs.fit_reward(encoder=str(enc), form="cubed", out=tmp_path / "x")
    with pytest.raises(virl.InputError, match="no such dataset folder"):
        virl.jobs.fit_reward(encoder=str(enc), form="squared", out=tmp_path / "y", data=tmp_path / "missing")
    with pytest.raises(virl.InputError, match="gripper"):
        virl.jobs.fit_reward(encoder=str(enc), form="squared", out=tmp_path / "z", embodiments=["gripper"])
    assert not (tmp_path / "z").exists()  # nothing written, not even the lock, when loading fails
    # An encoder whose recorded training data is gone (a built-in's, on another machine): --data.
    moved = tmp_path / "moved"
    moved.mkdir()
    (moved / "encoder.safetensors").write_bytes((enc / "encoder.safetensors").read_bytes())
    file = reward_file(enc)
    file["trained_on"]["data"] = str(tmp_path / "gone")
    (moved / "reward.json").write_text(json.dumps(file))
    with pytest.raises(virl.InputError, match="give --data"):
        virl.jobs.fit_reward(encoder=str(moved), form="squared", out=tmp_path / "b")
    assert (
        virl.jobs.fit_reward(encoder=str(moved), form="squared", out=tmp_path / "b", data=demos)["videos"]
        == 8
    )
