"""Training and evaluating learned controllers: smoke runs of SB3 PPO / SAC and Brax PPO on the CPU,
policy files (reload, identical actions, clear errors), seeded evaluation, config errors.

Kept cheap: one tiny drilling env (60-step episodes) shared by every run, so the batched env
step compiles once per process; the runs are a few hundred steps with 8-unit networks.
"""

import json
import re
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.config import ConfigError, load_config

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "train" / "smoke"


def _cfg(name, *overrides):
    from diffcell.training.config import TrainConfig

    return load_config(SMOKE / f"{name}.yaml", TrainConfig, list(overrides))


def _obs(n=5, seed=0):
    """Observations from real drilling states (contact wrenches, misalignments), scaled as the policy sees them."""
    from diffcell.training.envs import _vec_programs, make_task

    cfg = _cfg("drilling_sb3_ppo")
    task = make_task(cfg.env, cfg.env_kwargs, cfg.residual)
    reset, step = _vec_programs(task, cfg.num_envs)  # compiled by the smoke runs already
    s, _ = reset(jax.random.PRNGKey(seed))
    a = jnp.zeros((cfg.num_envs, task.action_size), jnp.float32)
    for i in range(30):
        s, (obs, *_) = step(s, a, jax.random.PRNGKey(i))
    return np.asarray(obs)


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    from diffcell.jobs.train import run_train

    run = tmp_path_factory.mktemp("ppo")
    summary = run_train(_cfg("drilling_sb3_ppo"), run)
    return run, summary


def test_sb3_ppo_smoke_run_writes_logs_checkpoint_and_policy(ppo_run):
    run, summary = ppo_run
    assert summary["steps"] >= 256
    rows = [json.loads(x) for x in (run / "evaluations.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows][0] == 0 and rows[-1]["step"] >= 256 and len(rows) >= 3  # periodic
    assert all(np.isfinite(r["return_mean"]) and 0 <= r["success_rate"] <= 1 for r in rows)
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "tb").iterdir())
    assert (run / "checkpoints" / "latest.zip").is_file() and (run / "progress.csv").stat().st_size > 0
    assert Path(summary["policy"]).is_file()


def test_saved_sb3_ppo_policy_reloads_with_identical_actions(ppo_run):
    """SB3's own predict (torch) against the JAX actor rebuilt from the file."""
    from stable_baselines3 import PPO

    from diffcell.training.policies import load_policy

    _, summary = ppo_run
    obs = _obs()
    ref, _ = PPO.load(summary["policy"], device="cpu").predict(obs, deterministic=True)
    pol = load_policy(summary["policy"], "diffcell/DrillingForce-v0")
    assert pol.kind == "sb3_ppo" and pol.residual_scale == 0.05
    np.testing.assert_allclose(np.asarray(pol.act(obs)), ref, atol=1e-6)
    assert np.abs(ref).max() > 0  # a non-trivial comparison


def test_sb3_ppo_is_reproducible_and_resumes(ppo_run, tmp_path):
    from diffcell.jobs.train import run_train
    from diffcell.training.policies import load_policy

    run, summary = ppo_run
    again = run_train(_cfg("drilling_sb3_ppo"), tmp_path)
    a, b = load_policy(summary["policy"]).params, load_policy(again["policy"]).params
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    resumed = run_train(_cfg("drilling_sb3_ppo", "total_timesteps=384"), tmp_path, resume=True)
    assert resumed["steps"] >= 384
    steps = [json.loads(x)["step"] for x in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] >= 384
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        run_train(_cfg("drilling_sb3_ppo"), tmp_path / "empty", resume=True)


def test_sb3_sac_smoke_run_and_reload(tmp_path):
    from stable_baselines3 import SAC

    from diffcell.jobs.train import run_train
    from diffcell.training.policies import load_policy

    summary = run_train(_cfg("drilling_sb3_sac"), tmp_path)
    assert summary["steps"] >= 256 and (tmp_path / "checkpoints" / "replay_buffer.pkl").is_file()
    obs = _obs()
    ref, _ = SAC.load(summary["policy"], device="cpu").predict(obs, deterministic=True)
    np.testing.assert_allclose(np.asarray(load_policy(summary["policy"]).act(obs)), ref, atol=1e-5)


def _adam_count(run_dir):
    from diffcell.training.policies import read_brax_blob

    blob = read_brax_blob(run_dir / "checkpoints" / "latest.msgpack")
    counts = [v for k, v in _flat(blob["optimizer"]) if k.endswith("count")]
    assert len(counts) == 1
    return int(counts[0]), int(blob["meta"]["steps"])


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", v


def test_brax_ppo_smoke_run_and_resume_with_the_optimiser_state(tmp_path):
    from diffcell.jobs.train import run_train
    from diffcell.training.policies import load_policy

    cfg = _cfg("drilling_brax_ppo")
    summary = run_train(cfg, tmp_path)
    assert summary["steps"] >= 320 and (tmp_path / "checkpoints" / "latest.msgpack").is_file()
    pol = load_policy(summary["policy"], "diffcell/DrillingForce-v0")
    a = np.asarray(pol.act(_obs()))
    assert a.shape == (4, 6) and np.all(np.abs(a) <= 1) and np.isfinite(a).all()
    # Adam's step count is the number of gradient updates: per PPO training step
    # (batch_size x unroll_length x num_minibatches env steps) num_minibatches x num_updates_per_batch
    h = cfg.hyperparameters
    per_step = h["batch_size"] * h["unroll_length"] * h["num_minibatches"]
    updates = h["num_minibatches"] * h["num_updates_per_batch"]
    count, steps = _adam_count(tmp_path)
    assert steps % per_step == 0 and count == steps // per_step * updates > 0
    resumed = run_train(_cfg("drilling_brax_ppo", f"total_timesteps={steps + 2 * per_step}"), tmp_path, resume=True)
    assert resumed["optimizer_restored"]
    count2, steps2 = _adam_count(tmp_path)
    assert steps2 == steps + 2 * per_step
    assert count2 == steps2 // per_step * updates  # continued from the saved state (afresh: 2 x updates)


_NORMAL_HEAD = {"distribution": "normal", "init_noise_std": 0.3, "mean_init_scale": 0.01}


@pytest.mark.parametrize("head", [{}, _NORMAL_HEAD], ids=["tanh_normal", "normal"])
def test_brax_policy_file_round_trip_matches_brax_inference(tmp_path, head):
    """Parameters saved to msgpack and reloaded act as brax's own inference function on the originals."""
    from brax.training.agents.ppo import networks as ppo_networks

    from diffcell.training.policies import brax_templates, load_policy, save_brax

    meta = {"env_id": "diffcell/DrillingForce-v0", "env_kwargs": {}, "residual_scale": None, "obs_size": 24,
            "action_size": 6, "network": {"policy_hidden_layer_sizes": [8, 8], "value_hidden_layer_sizes": [8],
                                          "activation": "swish", "normalize_observations": True, **head}}
    nets, norm, _, value = brax_templates(meta)
    policy = nets.policy_network.init(jax.random.PRNGKey(3))
    rng = np.random.default_rng(0)
    norm = norm.replace(mean=jnp.asarray(rng.normal(size=24), jnp.float32),
                        std=jnp.asarray(rng.uniform(0.5, 2.0, 24), jnp.float32))
    path = save_brax((norm, policy, value), tmp_path / "p", meta)
    obs = jnp.asarray(rng.normal(size=(7, 24)), jnp.float32)
    ref, _ = ppo_networks.make_inference_fn(nets)((norm, policy), deterministic=True)(obs, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(load_policy(str(path)).act(obs)), np.asarray(ref), atol=1e-6)


def test_brax_residual_head_starts_at_the_classical_controller():
    """``distribution: normal`` with ``mean_init_scale: 0``: the initial mean residual is exactly 0
    for any observation (the classical controller) and the exploration std is the configured one;
    brax's default head (mean and std out of a random last layer) starts with a nonzero residual."""
    from diffcell.training.brax_ppo import network_meta
    from diffcell.training.policies import brax_templates

    obs = jnp.asarray(np.random.default_rng(1).normal(size=(16, 24)) * 3.0, jnp.float32)
    brax_default = ["network.distribution=null", "network.init_noise_std=null", "network.mean_init_scale=null"]
    normal = ["network.distribution=normal", "network.init_noise_std=0.2", "network.mean_init_scale=0"]
    out = {}
    for name, overrides in (("default", brax_default), ("normal", normal)):
        cfg = _cfg("drilling_brax_ppo_residual", *overrides)
        nets, norm, _, _ = brax_templates({"obs_size": 24, "action_size": 6, "network": network_meta(cfg)})
        out[name] = nets.policy_network.apply(norm, nets.policy_network.init(jax.random.PRNGKey(cfg.seed)), obs)
    mean, std = out["normal"]
    assert np.all(np.asarray(mean) == 0.0)
    np.testing.assert_allclose(np.asarray(std), 0.2, rtol=1e-6)
    loc = np.asarray(out["default"])[:, :6]  # tanh-Gaussian: [loc, pre-softplus scale]
    assert np.abs(loc).max() > 1e-3


def test_missing_or_corrupt_policy_files_give_clear_errors(tmp_path, ppo_run, monkeypatch):
    from diffcell.training.policies import PolicyError, load_policy

    with pytest.raises(PolicyError, match="not found"):
        load_policy(str(tmp_path / "nope.zip"))
    (tmp_path / "bad.zip").write_bytes(b"not a zip at all")
    with pytest.raises(PolicyError, match="corrupt"):
        load_policy(str(tmp_path / "bad.zip"))
    (tmp_path / "bad.msgpack").write_bytes(b"\x00\x01garbage")
    with pytest.raises(PolicyError, match="corrupt"):
        load_policy(str(tmp_path / "bad.msgpack"))
    with zipfile.ZipFile(tmp_path / "plain.zip", "w") as zf:
        zf.writestr("data", "{}")
    with pytest.raises(PolicyError, match="not a diffcell policy"):
        load_policy(str(tmp_path / "plain.zip"))
    _, summary = ppo_run
    with pytest.raises(PolicyError, match="not diffcell/ThermalMonitoring-v0"):
        load_policy(summary["policy"], "diffcell/ThermalMonitoring-v0")
    monkeypatch.setenv("DIFFCELL_POLICY_DIR", str(tmp_path))
    with pytest.raises(PolicyError, match="no shipped policy 'ghost'"):
        load_policy("policy:ghost")
    (tmp_path / "mine.zip").write_bytes(Path(summary["policy"]).read_bytes())
    assert load_policy("policy:mine").kind == "sb3_ppo"
    # a real archive with garbage weights, or a record with fields of the wrong type: clear
    # errors (an UnpicklingError and an AttributeError escaped before)
    good = Path(summary["policy"])
    with zipfile.ZipFile(good) as src:
        members = {n: src.read(n) for n in src.namelist()}
    for name, change, message in (
            ("garbage_weights.zip", {"policy.pth": b"\x80\x04garbage"}, "corrupt or unreadable"),
            ("list_record.zip", {"diffcell.json": b"[1, 2]"}, "expected a mapping, got list"),
            ("bad_field.zip", {"diffcell.json": json.dumps({**json.loads(members["diffcell.json"]),
                                                             "env_id": ["x"]}).encode()},
             "'env_id' is a list")):
        with zipfile.ZipFile(tmp_path / name, "w") as zf:
            for n, data in {**members, **change}.items():
                zf.writestr(n, data)
        with pytest.raises(PolicyError, match=re.escape(message)):
            load_policy(str(tmp_path / name))


def test_classical_evaluation_is_deterministic_for_a_seed(ppo_run):
    """The same seeded episodes give the same scores; another seed draws other (randomised)
    episodes. (The classical controller: the residual task with a zero residual, which reuses the
    smoke run's compiled evaluation.)"""
    from diffcell.training.envs import make_task
    from diffcell.training.policies import load_policy
    from diffcell.training.runlog import Evaluator

    cfg = _cfg("drilling_sb3_ppo")
    task = make_task(cfg.env, cfg.env_kwargs, cfg.residual)
    pol = load_policy(ppo_run[1]["policy"])
    a = Evaluator(task, 2, 7).classical(pol.apply, pol.params)
    b = Evaluator(task, 2, 7).classical(pol.apply, pol.params)
    c = Evaluator(task, 2, 8).classical(pol.apply, pol.params)
    assert a == b and a["return_mean"] != c["return_mean"]
    assert ppo_run[1]["classical"]["episodes"] == 2


def test_comparison_statistics_are_student_t_intervals():
    from scipy import stats as st

    from diffcell.training.evaluate import statistics

    rng = np.random.default_rng(5)
    x = rng.normal(2.0, 0.5, 40)
    recs = [{"max_moment_Nm": float(v), "success": bool(v > 2), "settle_s": None if i % 4 == 0 else float(v)}
            for i, v in enumerate(x)]
    s = statistics(recs)
    half = st.t.ppf(0.975, 39) * x.std(ddof=1) / np.sqrt(40)
    np.testing.assert_allclose(s["max_moment_Nm"]["ci95"], [x.mean() - half, x.mean() + half], rtol=1e-12)
    assert s["settle_s"]["n"] == 30 and s["settle_s"]["undefined"] == 10
    k = int((x > 2).sum())
    assert s["success"]["rate"] == k / 40 and s["success"]["ci95"][0] < k / 40 < s["success"]["ci95"][1]


def test_brax_bench_paired_differences_are_per_episode_t_intervals():
    """bench/train_brax.py's randomised-set table: learned - classical per episode (the same seeded
    episodes), over the episodes where both define the metric; a count mismatch is an error."""
    import importlib.util

    from scipy import stats as st

    spec = importlib.util.spec_from_file_location("train_brax_bench", REPO / "bench" / "train_brax.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rng = np.random.default_rng(7)
    a, b = rng.normal(4.0, 1.0, 12), rng.normal(3.5, 1.0, 12)
    recs = ([{"controller": "classical", "episode": i, "max_tangential_N": float(v), "settle_s": float(v)}
             for i, v in enumerate(a)]
            + [{"controller": "p.msgpack", "episode": i, "max_tangential_N": float(v),
                "settle_s": None if i < 2 else float(v)} for i, v in enumerate(b)])
    d = bench.paired_differences(recs, "p.msgpack")
    diff = b - a
    half = st.t.ppf(0.975, 11) * diff.std(ddof=1) / np.sqrt(12)
    np.testing.assert_allclose(d["max_tangential_N"]["ci95"], [diff.mean() - half, diff.mean() + half], rtol=1e-12)
    assert d["settle_s"]["n"] == 10 and "episode" not in d
    np.testing.assert_allclose(d["settle_s"]["mean"], diff[2:].mean(), rtol=1e-12)
    with pytest.raises(ValueError, match="11 learned"):
        bench.paired_differences(recs[:-1], "p.msgpack")


@pytest.mark.parametrize("override, message", [
    ("hyperparameters.n_stepz=8", "unknown key(s) ['n_stepz']"),
    ("hyperparameters.seed=3", "set by diffcell train"),
    ("algorithm=a2c", "algorithm"),
    ("env=diffcell/Nope-v0", "env"),
    ("residual=2", "residual"),
    ("hyperparameters.batch_size=60", "multiple of batch_size"),
    ("network.init_noise_std=0.3", "distribution: normal only"),
])
def test_bad_training_configs_name_the_problem(override, message):
    with pytest.raises(ConfigError, match=None) as exc:
        _cfg("drilling_sb3_ppo", override)
    assert message in str(exc.value)


def test_bad_env_settings_and_cli_errors(tmp_path):
    from typer.testing import CliRunner

    from diffcell.cli import app
    from diffcell.training.envs import make_task

    with pytest.raises(ValueError, match="stiffnes"):
        make_task("diffcell/DrillingForce-v0", {"stiffnes": [1, 2]})
    with pytest.raises(ConfigError, match="batch_size x num_minibatches"):
        _cfg("drilling_brax_ppo", "num_envs=3")
    runner = CliRunner()
    r = runner.invoke(app, ["train", str(SMOKE / "drilling_sb3_ppo.yaml"), "--set", "total_timesteps=0",
                            "--out", str(tmp_path / "a")])
    assert r.exit_code == 2 and "total_timesteps" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["train", "--resume", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "config.yaml" in r.output
    r = runner.invoke(app, ["evaluate", "--env", "diffcell/DrillingForce-v0", "--controller",
                            str(tmp_path / "missing.zip"), "--config", str(REPO / "configs/eval/drilling_thesis.yaml"),
                            "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "policy file not found" in r.output
