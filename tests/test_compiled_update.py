"""``optim.compile``: the compiled SAC update computes what the eager one does (to float
rounding, with the same random numbers), a compiled update is deterministic, and a missing C++
compiler is a clear error before anything runs; a compiled run trains, checkpoints and resumes.
(The presets do not compile: ``test_sac_example.py`` covers the eager loop.)"""

from __future__ import annotations

from typing import Any

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

import warnings  # noqa: E402

from virl.errors import ConfigError  # noqa: E402
from virl.rl.config import load_config  # noqa: E402

with warnings.catch_warnings():  # TorchRL's collectors warn of their own deprecations on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from virl.rl.factories import (
        make_collector,
        make_environment,
        make_loss_module,
        make_optimizer,
        make_replay_buffer,
        make_sac_agent,
    )
    from virl.rl.update import check_compiler, make_update

pytestmark = [
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    # dynamo, tracing the detached loss tensordict, touches `.grad` of non-leaf tensors
    pytest.mark.filterwarnings("ignore:The .grad attribute of a Tensor that is not a leaf:UserWarning"),
]

SMALL = [
    "env.id=VIRL-SweepToGoal-1debris",
    "collector.num_envs=2",
    "network.hidden_sizes=[32,32]",
    "optim.batch_size=32",
]


def replay_batch(cfg: dict[str, Any]) -> Any:
    """A replay batch of random-action steps (the same for every call)."""
    torch.manual_seed(0)
    env, _ = make_environment(cfg)
    _, actor = make_sac_agent(cfg, env)
    rb = make_replay_buffer(cfg)
    for data in make_collector(cfg, env, actor, total_frames=64, init_random_frames=64):
        rb.extend(data.reshape(-1))
    return rb.sample().clone(), env


def one_run(cfg: dict[str, Any], compiled: bool, batch: Any, env: Any, updates: int) -> dict[str, Any]:
    torch.manual_seed(1)
    model, _ = make_sac_agent(cfg, env)
    loss_module, _ = make_loss_module(cfg, model)
    optimizers = make_optimizer(cfg, loss_module)
    update = make_update({**cfg, "optim": {**cfg["optim"], "compile": compiled}}, loss_module, optimizers)
    torch.manual_seed(2)  # the actor's samples inside the loss
    losses = [update(batch.clone(), True)["loss_qvalue"].item() for _ in range(updates)]
    named = dict(loss_module.named_parameters())
    return {
        "losses": losses,
        "params": {k: p.detach().clone() for k, p in named.items()},
        "grads": {k: p.grad.detach().clone() for k, p in named.items() if p.grad is not None},
    }


def test_the_compiled_update_equals_the_eager_one_to_rounding() -> None:
    cfg = load_config("cpu", SMALL)
    batch, env = replay_batch(cfg)
    eager = one_run(cfg, False, batch, env, updates=1)
    comp = one_run(cfg, True, batch, env, updates=1)
    # Same inputs, same random numbers: the loss agrees to float rounding ...
    assert comp["losses"][0] == pytest.approx(eager["losses"][0], rel=1e-5)
    # ... every gradient of the critics, the actor and the temperature ...
    assert eager["grads"].keys() == comp["grads"].keys() and len(eager["grads"]) > 6
    for k, g in eager["grads"].items():
        torch.testing.assert_close(comp["grads"][k], g, rtol=1e-4, atol=1e-6, msg=k)
    # ... and the parameters after Adam's step (lr 1e-3: a wrong step would move them by ~1e-3).
    for k, p in eager["params"].items():
        torch.testing.assert_close(comp["params"][k], p, rtol=0, atol=1e-5, msg=k)
    moved = one_run(cfg, False, batch, env, updates=0)["params"]
    assert any((moved[k] - p).abs().max() > 1e-4 for k, p in eager["params"].items())


def test_a_compiled_update_is_deterministic() -> None:
    cfg = load_config("cpu", SMALL)
    batch, env = replay_batch(cfg)
    a = one_run(cfg, True, batch, env, updates=3)
    b = one_run(cfg, True, batch, env, updates=3)
    assert a["losses"] == b["losses"]
    for k, p in a["params"].items():
        assert torch.equal(p, b["params"][k]), k


def test_a_missing_cxx_compiler_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CXX", "no-such-cxx-compiler")
    with pytest.raises(ConfigError, match=r"no-such-cxx-compiler.*optim\.compile=false"):
        check_compiler()
    cfg = load_config("cpu", [*SMALL, "optim.compile=true"])
    with pytest.raises(ConfigError, match="C\\+\\+ compiler"):
        make_update(cfg, None, {})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"optim\.compile must be true or false, got 'fast'"):
        make_update(load_config("cpu", [*SMALL, "optim.compile=fast"]), None, {})  # type: ignore[arg-type]
    # Eager needs no compiler.
    assert callable(make_update({**cfg, "optim": {**cfg["optim"], "compile": False}}, None, {}))  # type: ignore[arg-type]


def test_a_compiled_run_trains_checkpoints_and_resumes(tmp_path: Any) -> None:
    from virl.rl import train

    over = [
        *SMALL,
        "optim.compile=true",
        "optim.policy_delay=2",  # both variants of the update: with and without the actor's step
        "collector.init_random_steps=64",
        "collector.steps_per_batch=4",
        "eval.every=128",
        "eval.episodes=2",
        "checkpoint.every=128",
        "logger.tensorboard=false",
        "logger.progress=false",
    ]
    run = tmp_path / "run"

    def rows() -> list[dict[str, str]]:
        lines = (run / "metrics.csv").read_text().splitlines()
        keys = lines[0].split(",")
        return [dict(zip(keys, line.split(","), strict=True)) for line in lines[1:]]

    first = train(load_config("cpu", [*over, "collector.total_steps=128"]), run, progress=False)
    assert first["updates"] == 72 and rows()[0]["loss_qvalue"] != ""
    before = rows()
    res = train(load_config("cpu", [*over, "collector.total_steps=256"]), run, resume=True, progress=False)
    assert res["env_steps"] == 256 and res["updates"] == 200
    after = rows()
    assert after[0] == before[0] and [r["env_steps"] for r in after] == ["128", "256"]
    assert float(after[1]["loss_qvalue"]) != float(before[0]["loss_qvalue"])
