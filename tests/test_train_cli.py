"""CLI of `python -m c2e_jax.train`: parsing, presets, --help and the one-line errors.

None of these cases may compile anything: `make_train` is patched to fail if reached.
"""

from __future__ import annotations

import dataclasses

import pytest

from c2e_jax import algos
from c2e_jax.algos.c2e.config import C2EConfig
from c2e_jax.train import cli, trainer
from c2e_jax.train import driver as train_mod


@pytest.fixture(autouse=True)
def no_compile(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("make_train reached: errors must come before any compilation")

    monkeypatch.setattr(trainer, "make_train", boom)


def run_main(argv, capsys):
    rc = train_mod.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.parametrize("argv, words", [
    (["episdes=5"], ["unknown key 'episdes'", "did you mean 'episodes'"]),
    (["seeds=abc"], ["seeds='abc'", "expected int"]),
    (["seeds=2.5"], ["seeds='2.5'", "expected int"]),
    (["progress=maybe"], ["progress", "expected bool"]),
    (["seeds=0"], ["seeds=0", "must be >= 1"]),
    (["n_envs=-3"], ["n_envs=-3", "must be >= 1"]),
    (["env=co_com"], ["env='co_com'", "did you mean 'co_comm'", "rover_tower"]),
    (["algo=c2e_maxmn"], ["algo='c2e_maxmn'", "c2e_maxmin"]),
    (["algo.ensemble_siz=3"], ["algo.ensemble_siz", "did you mean 'ensemble_size'"]),
    (["algo.ensemble_size=0"], ["algo:", "ensemble_size"]),
    (["algo.target_mode=max"], ["algo:", "target_mode"]),
    (["sweep.ensemble_size=[1,3]"], ["sweep.ensemble_size", "cannot be swept"]),
    (["sweep.batch_size=[256,512]"], ["sweep.batch_size", "cannot be swept"]),
    (["sweep.dropout=0.1"], ["sweep.dropout", "expected a list"]),
    (["sweep.dropout=[0.1,1.5]"], ["sweep.dropout=1.5", "dropout"]),
    (["sweep.nonsense=[1]"], ["sweep.nonsense", "unknown sweep field"]),
    (["seeds"], ["expected key=value"]),
    (["env=co_tc", "episodes=1e7", "buffer_capacity=1e9", "seeds=5"],
     ["buffer_capacity=1000000000", "GiB", "lower buffer_capacity or seeds"]),
])
def test_errors_are_one_line_and_exit_nonzero(argv, words, capsys):
    rc, out, err = run_main(argv, capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_resume_errors(tmp_path, capsys):
    rc, _, err = run_main([f"resume={tmp_path}"], capsys)
    assert rc == 2 and "no config.json" in err
    (tmp_path / "checkpoints" / "12").mkdir(parents=True)
    rc, _, err = run_main([f"out={tmp_path}", "episodes=120"], capsys)
    assert rc == 2 and "already holds a run" in err and "resume=" in err


def test_help_lists_every_field(capsys):
    rc, out, _ = run_main(["--help"], capsys)
    assert rc == 0
    for name, f in cli.TOP_FIELDS.items():
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name + " "))
        assert repr(f.default) in line and f.metadata["help"][:20] in line
    default = C2EConfig()
    for f in dataclasses.fields(C2EConfig):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(f"algo.{f.name} "))
        assert repr(getattr(default, f.name)) in line
    for algo in algos.names():
        assert algo in out
    for learner in algos.learners():
        for sw in learner.sweepable_fields:
            assert sw in out
        # every field of every learner config has its one-line help (base.field metadata),
        # and --help prints it
        for name, (_tp, _default, help_) in cli.learner_fields(learner.config_cls).items():
            assert help_, f"{learner.config_cls.__name__}.{name} has no help"
            assert help_.split()[0] in out


def test_presets_and_overrides():
    c = cli.parse_args(["env=rover_tower", "algo=c2e_no_en_cl", "algo.lr=5e-4",
                        "algo.actor_hidden=[64,64]", "seeds=3", "episodes=1200"])
    lc = c.learner_config()
    assert (lc.ensemble_size, lc.num_candidates, lc.contrastive_weight) == (1, 1, 0.0)
    assert lc.actor_lr == lc.critic_lr == 5e-4 and lc.actor_hidden == (64, 64)
    assert c.T == 25 and c.num_iterations == 100 and c.capacity == 100 * 25 * 12
    assert cli.parse_args(["algo=c2e_maxmin"]).learner_config().target_mode == "min"
    assert cli.parse_args(["algo=c2e_average"]).learner_config().target_mode == "mean"
    assert cli.parse_args(["algo=c2e_no_cl"]).learner_config().contrastive_weight == 0.0
    assert cli.parse_args(["env=co_tc"]).T == 100
    # an optional field goes back to None from the command line
    c = cli.parse_args(["algo.contrastive_batch=256"]).learner_config()
    assert c.contrastive_batch == 256
    assert cli.parse_args(["algo.contrastive_batch=none"]).learner_config().contrastive_batch \
        is None
    # episodes are counted as MAAC counts them: ceil(episodes / n_envs) iterations
    assert cli.parse_args(["episodes=1205"]).num_iterations == 101


def test_learner_drift_against_a_saved_learner_config():
    """`TrainConfig.learner_drift` / `pinned_to`, the basis of resuming a run whose preset
    changed: tuples compare with their JSON lists, a field the saved config lacks counts as
    the class default, nothing saved means no drift."""
    import dataclasses
    import json

    c = cli.parse_args(["algo=c2e_no_cl", "algo.actor_hidden=[64,64]"])
    saved = json.loads(json.dumps(dataclasses.asdict(c.learner_config())))
    assert c.learner_drift(saved) == {} and c.learner_drift({}) == {}
    older = {k: v for k, v in saved.items() if k != "key_tau"}  # written before key_tau
    assert c.learner_drift(older) == {}
    old = {**saved, "dropout": 0.2, "actor_hidden": [32], "key_tau": 0.9}
    drift = c.learner_drift(old)
    assert drift == {"dropout": (0.2, 0.01), "actor_hidden": ([32], [64, 64]),
                     "key_tau": (0.9, 0.995)}
    pinned, d2 = c.pinned_to(old)
    assert d2 == drift and pinned.learner_drift(old) == {}
    lc = pinned.learner_config()
    assert (lc.dropout, lc.actor_hidden, lc.key_tau, lc.contrastive_weight) == (
        0.2, (32,), 0.9, 0.0)
    assert c.pinned_to(saved) == (c, {})
    # the pinned overrides have the form the command line gives them (tuples, not lists)
    given = cli.parse_args(["algo=c2e_no_cl", "algo.actor_hidden=[32]", "algo.dropout=0.2",
                            "algo.key_tau=0.9"])
    assert pinned.algo_overrides == given.algo_overrides


def test_sweep_grid_and_config_roundtrip():
    c = cli.parse_args(["sweep.lr=[1e-3,5e-4]", "sweep.dropout=[0.01,0.1]", "seeds=2",
                        "episodes=120"])
    pts = c.sweep_points
    assert len(pts) == 4 and c.num_runs == 8
    assert pts[1] == {"actor_lr": 1e-3, "critic_lr": 1e-3, "dropout": 0.1}
    assert trainer.run_seeds(c) == [0, 1] * 4
    back = cli.TrainConfig.from_dict(c.to_dict())
    assert back == c


def test_a_replay_too_big_for_memory_is_refused_before_tracing(monkeypatch):
    """The pre-trace memory check: the buffers' bytes against max_memory_fraction of the
    host's available memory (patched to 1 GiB here), a one-line error naming the fix."""
    import envs_jax
    from c2e_jax.train import driver, sharding
    from c2e_jax.train.config import ConfigError

    monkeypatch.setattr(sharding, "host_memory_bytes", lambda: 2**30)
    env = envs_jax.make("co_tc")
    ok = cli.parse_args(["env=co_tc", "algo=qmix", "episodes=24", "seeds=2"])
    mem = driver.check_memory(ok, env)  # 2 x 2,400 transitions x 5,568 B: 26 MiB
    assert mem["total_bytes"] == 2 * 2400 * 5568
    big = cli.parse_args(["env=co_tc", "algo=qmix", "episodes=2000", "seeds=2"])
    with pytest.raises(ConfigError, match=r"buffer_capacity=200400: .* lower buffer_capacity "
                                          r"or seeds"):
        driver.check_memory(big, env)
