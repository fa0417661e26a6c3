"""``python -m virl.rl.watch RUN``: what a trained SAC policy does, as a GIF, with the reward it
was trained on.

    python -m virl.rl.watch runs/sac-gripper                  # RUN/policy.gif and RUN/policy.json
    python -m virl.rl.watch runs/sac-gripper --episodes 4 --seed 7 --size 160 --out gripper.gif

Loads the run's checkpoint (``RUN/checkpoint.pt``: the actor as last saved, and the config it was
trained with), plays ``--episodes`` episodes side by side with the policy's mean action (as the
run's evaluations do) and renders every step. By default the layouts are the run's evaluation
layouts (seeds ``seed + eval.seed_offset + i``), so with ``--episodes`` equal to the run's
``eval.episodes`` the final scores are those of the run's evaluation at the checkpoint's step
(a finished run evaluates and checkpoints at its last step). Each frame is captioned with the
step, the eval score (debris in the goal) and the reward the learner saw: the run's
``env.reward`` (the env's, the sparse one, or the learned one, before ``reward_scale`` and
``reward_loc``). Writes the GIF, a JSON with each episode's per-step reward and eval score,
and (with matplotlib) a PNG of both against the step, all atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from virl.atomic_write import atomic_path, write_text_atomic
from virl.errors import InputError, VirlError

__all__ = ["caption_strip", "main", "watch"]

#: Caption strip under each frame, pixels: two lines of PIL's built-in font (6 px a character,
#: so a line of the captions fits frames of 96 px and more).
CAPTION_PX = 24


def _load_checkpoint(run: Path) -> dict[str, Any]:
    from virl.rl.loop import CHECKPOINT

    path = run / CHECKPOINT
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint here (RUN must be the --out folder of a virl.rl run)")
    ckpt = torch.load(path, weights_only=False, map_location="cpu")
    if not isinstance(ckpt, dict) or "config" not in ckpt or "loss_module" not in ckpt:
        raise InputError(f"{path}: not a virl.rl checkpoint (no config or loss_module)")
    return ckpt


def caption_strip(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` (H, W, 3) uint8 with a black strip of :data:`CAPTION_PX` rows under it, ``text``
    (up to two lines) written in it with PIL's built-in bitmap font."""
    from PIL import Image, ImageDraw

    h, w, _ = frame.shape
    img = Image.new("RGB", (w, h + CAPTION_PX))
    img.paste(Image.fromarray(frame), (0, 0))
    ImageDraw.Draw(img).text((2, h), text, fill=(255, 255, 255))
    return np.asarray(img)


def watch(
    run: str | Path,
    out: str | Path | None = None,
    episodes: int = 2,
    seed: int | None = None,
    size: int = 128,
    every: int = 1,
    fps: float = 15.0,
) -> dict[str, Any]:
    """Plays the run's policy (see the module docs) and writes the GIF to ``out`` (default
    ``RUN/policy.gif``) and its numbers next to it (same name, ``.json``); returns them."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from virl.rl.factories import apply_env_transforms, env_maker, make_loss_module, make_sac_agent

    run = Path(run)
    if episodes < 1:
        raise InputError(f"--episodes must be at least 1, got {episodes}")
    if not 16 <= size <= 1024:
        raise InputError(f"--size must be 16 to 1024 pixels, got {size}")
    if every < 1:
        raise InputError(f"--every must be at least 1, got {every}")
    if not fps > 0:
        raise InputError(f"--fps must be positive, got {fps}")
    gif = Path(out) if out is not None else run / "policy.gif"
    if gif.suffix.lower() != ".gif":
        raise InputError(f"--out must name a .gif file, got {gif}")
    ckpt = _load_checkpoint(run)
    cfg: dict[str, Any] = dict(ckpt["config"])
    env_cfg = dict(cfg["env"])
    env_cfg["kwargs"] = {**(env_cfg.get("kwargs") or {}), "render_mode": "rgb_array", "frame_size": size}
    cfg["env"] = env_cfg
    cfg["device"] = "cpu"
    layout_seed = int(cfg["seed"]) + int(cfg["eval"]["seed_offset"]) if seed is None else int(seed)

    # The learner's reward (learned_reward=True), without its scale and shift.
    env = apply_env_transforms(
        env_maker(cfg, episodes),
        int(env_cfg["frame_stack"]),
        sort=bool(env_cfg.get("sort_debris", False)),
    )
    try:
        model, actor = make_sac_agent(cfg, env)
        loss_module, _ = make_loss_module(cfg, model)
        loss_module.load_state_dict(ckpt["loss_module"])  # the actor's parameters are the loss module's
        native = env.base_env._env.unwrapped
        steps = int(native.max_episode_steps)

        frames: list[tuple[np.ndarray, ...]] = []
        env.set_seed(layout_seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            td = env.reset()
            frames.append(native.render())
            # TorchRL calls the callback after every step but the last
            td = env.rollout(
                steps,
                actor,
                auto_reset=False,
                tensordict=td,
                break_when_any_done=False,
                callback=lambda _env, _td: frames.append(native.render()),
            )
            frames.append(native.render())
    finally:
        env.close()
    reward = td["next", "reward"].reshape(episodes, -1).numpy()
    score = td["next", "eval_score"].reshape(episodes, -1).numpy()
    score0 = td["eval_score"][:, :1].reshape(episodes, 1).numpy()
    score_t = np.concatenate([score0, score], axis=1)  # frame t's score, t = 0..steps
    reward_t = np.concatenate([np.full((episodes, 1), np.nan, dtype=np.float32), reward], axis=1)

    images = []
    for t in range(0, len(frames), every):
        tiles = []
        for e in range(episodes):
            r = "" if np.isnan(reward_t[e, t]) else f"reward {reward_t[e, t]:+.3f}"
            tiles.append(caption_strip(frames[t][e], f"t {t} score {score_t[e, t]:.2f}\n{r}"))
        images.append(np.concatenate(tiles, axis=1))
    _write_gif(gif, images, fps)

    result: dict[str, Any] = {
        "run": str(run),
        "gif": str(gif),
        "env_id": cfg["env"]["id"],
        "embodiment": cfg["env"]["embodiment"],
        "reward": cfg["env"]["reward"],
        "encoder": cfg["env"].get("encoder"),
        "env_steps_trained": int(ckpt.get("state", {}).get("env_steps", -1)),
        "layout_seeds": [layout_seed + e for e in range(episodes)],
        "final_eval_score": [round(float(s), 5) for s in score[:, -1]],
        "final_eval_score_mean": round(float(score[:, -1].mean()), 5),
        "episodes": [
            {
                "reward": [round(float(v), 6) for v in reward[e]],
                "eval_score": [round(float(v), 5) for v in score[e]],
            }
            for e in range(episodes)
        ],
    }
    title = f"{result['embodiment']}, {result['reward']} reward, {result['env_steps_trained']} env steps"
    if _save_plot(gif.with_suffix(".png"), reward, score, title):
        result["plot"] = str(gif.with_suffix(".png"))
    write_text_atomic(gif.with_suffix(".json"), json.dumps(result, indent=1) + "\n")
    return result


def _save_plot(path: Path, reward: np.ndarray, score: np.ndarray, title: str) -> bool:
    """Per episode, the learner's reward (top) and the eval score (bottom) against the step;
    False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    steps = np.arange(1, reward.shape[1] + 1)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
    for e in range(reward.shape[0]):
        top.plot(steps, reward[e], lw=1.2, label=f"episode {e}")
        bottom.step(steps, score[e], where="post", lw=1.2)
    top.set(ylabel="learner's reward", title=title)
    bottom.set(xlabel="step", ylabel="eval score", ylim=(-0.05, 1.05))
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    if reward.shape[0] <= 8:
        top.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return True


def _write_gif(path: Path, images: list[np.ndarray], fps: float) -> None:
    from PIL import Image

    pil = [Image.fromarray(i) for i in images]
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        pil[0].save(tmp, save_all=True, append_images=pil[1:], duration=round(1000 / fps), loop=0)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m virl.rl.watch",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run", type=Path, help="a virl.rl run folder (its checkpoint.pt)")
    p.add_argument("--out", type=Path, help="the GIF (default RUN/policy.gif); numbers beside it (.json)")
    p.add_argument("--episodes", type=int, default=2, help="episodes side by side (default 2)")
    p.add_argument("--seed", type=int, help="first layout seed (default: the run's first evaluation layout)")
    p.add_argument("--size", type=int, default=128, help="frame side, pixels (default 128)")
    p.add_argument("--every", type=int, default=1, help="keep every n-th frame (default 1)")
    p.add_argument("--fps", type=float, default=15.0, help="GIF frames per second (default 15)")
    args = p.parse_args(argv)
    try:
        res = watch(args.run, args.out, args.episodes, args.seed, args.size, args.every, args.fps)
    except VirlError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    scores = ", ".join(f"{s:.2f}" for s in res["final_eval_score"])
    print(f"{res['gif']}: {len(res['episodes'])} episodes, final eval_score {scores}")


if __name__ == "__main__":
    main()
