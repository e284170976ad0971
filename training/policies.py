"""Learned policies as pure JAX functions: saving, loading, and the controller hooks of the
evaluation jobs.

Policy files (one file each, small):

* **SB3** (``*.zip``): the stable-baselines3 archive (``model.save``) plus a ``diffcell.json``
  member (env id, env settings, residual scale, algorithm) that SB3 itself ignores. Loading
  reads the torch weights once and rebuilds the deterministic actor as a JAX function: PPO
  ``clip(mean(obs), -1, 1)``, SAC ``tanh(mu(obs))`` -- what ``model.predict(obs,
  deterministic=True)`` returns, so evaluation runs inside ``jit``/``vmap``/``lax.scan``.
* **Brax PPO** (``*.msgpack``): flax msgpack of ``{"meta": json, "normalizer": ..., "policy":
  ...}`` -- the observation normaliser and policy-network parameters and the network config
  (hidden sizes, activation) needed to rebuild the network with brax's ``make_ppo_networks``.

``load_policy(ref)`` takes a path or ``policy:NAME`` (a file ``NAME.zip`` / ``NAME.msgpack`` in
the repository's ``policies/`` folder, or ``$DIFFCELL_POLICY_DIR``). Every failure -- missing
file, not a policy, corrupt archive or record, wrong env -- is a :class:`PolicyError` with the
path. Trust: loading never runs code from a file. An SB3 archive's ``policy.pth`` is read with
torch's weights-only unpickler (tensors only) and its ``diffcell.json`` as JSON; SB3's own
pickled members are not read. A Brax file is msgpack and JSON. Policies are loaded only from
the paths (or ``policy:`` names) the user gives.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PolicyError", "LearnedPolicy", "load_policy", "is_policy_ref", "policy_dir", "sb3_actor_params",
           "save_sb3", "save_brax", "drilling_controller", "thermal_policy", "META_MEMBER"]

META_MEMBER = "diffcell.json"
_ACTIVATIONS = {"tanh": jnp.tanh, "relu": jax.nn.relu, "elu": jax.nn.elu, "silu": jax.nn.silu,
                "swish": jax.nn.silu, "leaky_relu": jax.nn.leaky_relu, "gelu": jax.nn.gelu}
_SUFFIXES = (".zip", ".msgpack")


class PolicyError(Exception):
    """A policy file cannot be used (missing, corrupt, or for another environment)."""


def policy_dir() -> Path:
    """Folder of the shipped policies: ``$DIFFCELL_POLICY_DIR`` or ``<repository>/policies``."""
    env = os.environ.get("DIFFCELL_POLICY_DIR")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "policies"


def is_policy_ref(name: str) -> bool:
    """Whether a ``--controller`` value names a policy (``policy:NAME`` or a policy file path)."""
    return name.startswith("policy:") or name.endswith(_SUFFIXES) or os.sep in name


def _resolve(ref: str) -> Path:
    if ref.startswith("policy:"):
        name = ref[len("policy:"):]
        folder = policy_dir()
        for suffix in _SUFFIXES:
            if (folder / f"{name}{suffix}").is_file():
                return folder / f"{name}{suffix}"
        known = sorted(p.stem for p in folder.glob("*") if p.suffix in _SUFFIXES) if folder.is_dir() else []
        raise PolicyError(f"no shipped policy {name!r} in {folder}; known: {known}")
    path = Path(ref)
    if not path.is_file():
        raise PolicyError(f"{path}: policy file not found")
    return path


@dataclasses.dataclass(frozen=True, eq=False)
class LearnedPolicy:
    """A deterministic learned actor.

    Attributes:
      kind: ``"sb3_ppo"``, ``"sb3_sac"`` or ``"brax_ppo"``; path: where it was loaded from;
      meta: the training record (``env_id``, ``env_kwargs``, ``residual_scale``, ``algorithm``...);
      params: pytree of arrays; apply: ``apply(params, obs_scaled (..., obs)) -> action (..., act)``.
    """

    kind: str
    path: str
    meta: dict
    params: Any
    apply: Callable

    @property
    def env_id(self) -> str:
        return self.meta["env_id"]

    @property
    def residual_scale(self) -> float | None:
        return self.meta.get("residual_scale")

    def task(self):
        from diffcell.training.envs import make_task

        return make_task(self.env_id, self.meta.get("env_kwargs") or {}, self.residual_scale)

    def act(self, obs_scaled):
        """Network action in [-1, 1] from the scaled observation (any leading batch shape)."""
        return self.apply(self.params, obs_scaled)

    def check_env(self, env_id: str) -> None:
        if env_id != self.env_id:
            raise PolicyError(f"{self.path}: a policy for {self.env_id}, not {env_id}")


# ---------------------------------------------------------------------- SB3


def _mlp(params, x, activation):
    for W, b in params["hidden"]:
        x = activation(x @ W + b)
    W, b = params["out"]
    return x @ W + b


def sb3_actor_params(model) -> tuple[str, dict, str]:
    """(kind, params, activation name) of the deterministic actor of an SB3 PPO or SAC model."""
    import torch

    def linears(module):
        return [(m.weight.detach().cpu().numpy().T.astype(np.float32), m.bias.detach().cpu().numpy().astype(np.float32))
                for m in module.modules() if isinstance(m, torch.nn.Linear)]

    name = type(model).__name__
    if name == "PPO":
        pol = model.policy
        if pol.squash_output or type(pol.action_dist).__name__ != "DiagGaussianDistribution":
            raise PolicyError("only PPO MlpPolicy with a diagonal Gaussian (no squashing) is supported")
        hidden = linears(pol.mlp_extractor.policy_net)
        out = linears(pol.action_net)[0]
        return "sb3_ppo", {"hidden": hidden, "out": out}, _torch_activation(pol.activation_fn)
    if name == "SAC":
        actor = model.policy.actor
        hidden = linears(actor.latent_pi)
        out = linears(actor.mu)[0]
        return "sb3_sac", {"hidden": hidden, "out": out}, _torch_activation(actor.activation_fn)
    raise PolicyError(f"unsupported SB3 algorithm {name}; expected PPO or SAC")


def _torch_activation(cls) -> str:
    n = cls.__name__.lower()
    names = {"tanh": "tanh", "relu": "relu", "elu": "elu", "silu": "silu", "leakyrelu": "leaky_relu", "gelu": "gelu"}
    if n not in names:
        raise PolicyError(f"unsupported activation {cls.__name__}")
    return names[n]


@functools.lru_cache(maxsize=None)  # one function object per kind: compiled evaluations are reused
def _sb3_apply(kind: str, activation: str):
    f = _ACTIVATIONS[activation]
    if kind == "sb3_ppo":
        return lambda p, obs: jnp.clip(_mlp(p, obs, f), -1.0, 1.0)
    return lambda p, obs: jnp.tanh(_mlp(p, obs, f))


def save_sb3(model, path: str | Path, meta: dict) -> Path:
    """``model.save(path)`` plus the ``diffcell.json`` member; returns the path (``.zip``)."""
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.zip")
    model.save(tmp)
    kind, _, activation = sb3_actor_params(model)
    with zipfile.ZipFile(tmp, "a") as zf:
        zf.writestr(META_MEMBER, json.dumps({**meta, "kind": kind, "activation": activation}, indent=1))
    os.replace(tmp, path)
    return path


# The policy record's fields and their types (diffcell.json / the Brax blob's meta).
_META_TYPES = {"env_id": str, "obs_size": int, "action_size": int, "kind": str, "activation": str,
               "env_kwargs": dict, "residual_scale": (int, float, type(None))}


def _check_meta(path: Path, meta) -> None:
    """The policy record is a mapping whose known fields have their types (a clear
    :class:`PolicyError` otherwise, before anything else of the file is read)."""
    if not isinstance(meta, dict):
        raise PolicyError(f"{path}: corrupt policy record (expected a mapping, got {type(meta).__name__})")
    for key, types in _META_TYPES.items():
        if key in meta and (not isinstance(meta[key], types) or isinstance(meta[key], bool)):
            raise PolicyError(f"{path}: corrupt policy record ({key!r} is a {type(meta[key]).__name__})")


def _load_sb3(path: Path) -> LearnedPolicy:
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            if META_MEMBER not in names:
                raise PolicyError(f"{path}: not a diffcell policy (no {META_MEMBER} in the archive; "
                                  "train with `diffcell train`)")
            meta = json.loads(zf.read(META_MEMBER).decode("utf-8"))
            if "policy.pth" not in names:
                raise PolicyError(f"{path}: corrupt SB3 archive (no policy.pth)")
            import torch

            _check_meta(path, meta)
            # weights_only: the tensors alone are unpickled, never code (SB3's own load would
            # unpickle the whole archive); anything else in policy.pth is refused
            state = torch.load(io.BytesIO(zf.read("policy.pth")), map_location="cpu", weights_only=True)
    except PolicyError:
        raise
    except Exception as exc:  # zipfile, json and torch's weights-only unpickler raise many types
        raise PolicyError(f"{path}: corrupt or unreadable policy file ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict):
        raise PolicyError(f"{path}: corrupt SB3 policy weights (policy.pth holds no state dict)")
    kind = meta.get("kind")
    prefix = {"sb3_ppo": ("mlp_extractor.policy_net.", "action_net."), "sb3_sac": ("actor.latent_pi.", "actor.mu.")}
    if kind not in prefix:
        raise PolicyError(f"{path}: unknown policy kind {kind!r}")
    hid_prefix, out_prefix = prefix[kind]

    def layers(pre):
        idx = sorted({int(k[len(pre):].split(".")[0]) for k in state if k.startswith(pre) and k.endswith(".weight")
                      and k[len(pre):].split(".")[0].isdigit()})
        return [(state[f"{pre}{i}.weight"].numpy().T.astype(np.float32), state[f"{pre}{i}.bias"].numpy().astype(np.float32))
                for i in idx]

    try:
        hidden = layers(hid_prefix)
        out = (state[f"{out_prefix}weight"].numpy().T.astype(np.float32), state[f"{out_prefix}bias"].numpy().astype(np.float32))
    except KeyError as exc:
        raise PolicyError(f"{path}: corrupt SB3 policy weights (missing {exc})") from None
    params = jax.tree_util.tree_map(jnp.asarray, {"hidden": hidden, "out": out})
    return LearnedPolicy(kind, str(path), meta, params, _sb3_apply(kind, meta.get("activation", "tanh")))


# ---------------------------------------------------------------------- Brax


def brax_networks(meta: dict):
    """The brax PPO networks of a policy's network config (``meta["network"]``)."""
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    net = meta["network"]
    return ppo_networks.make_ppo_networks(
        meta["obs_size"], meta["action_size"],
        preprocess_observations_fn=running_statistics.normalize if net.get("normalize_observations", True)
        else (lambda x, y: x),
        **brax_network_kwargs(net))


def brax_network_kwargs(net: dict) -> dict:
    """``make_ppo_networks`` keyword arguments of a network config (``meta["network"]``, as
    :func:`diffcell.training.brax_ppo.network_meta` writes it): hidden sizes, activation and the
    policy head. Files without the head keys (older runs) get brax's default head."""
    import flax.linen as nn

    kw = {"policy_hidden_layer_sizes": tuple(net["policy_hidden_layer_sizes"]),
          "value_hidden_layer_sizes": tuple(net["value_hidden_layer_sizes"]),
          "activation": getattr(nn, net.get("activation", "swish"))}
    if net.get("distribution") == "normal":
        # State-independent std (a parameter, log-parametrised so it stays positive), and the
        # mean layer initialised at scale ``mean_init_scale`` of lecun-uniform: ~0 starts a
        # residual policy at the classical controller.
        kw.update(distribution_type="normal", noise_std_type="log",
                  init_noise_std=float(net.get("init_noise_std") or 1.0))
        scale = net.get("mean_init_scale")
        if scale is not None:
            kw.update(mean_kernel_init_fn=((lambda: jax.nn.initializers.zeros) if scale == 0 else
                                           jax.nn.initializers.variance_scaling),
                      mean_kernel_init_kwargs=(None if scale == 0 else
                                               {"scale": float(scale), "mode": "fan_in", "distribution": "uniform"}))
    return kw


def save_brax(params, path: str | Path, meta: dict) -> Path:
    """Write ``(normalizer_params, policy_params[, value])`` and ``meta`` as one flax msgpack file."""
    from flax import serialization

    path = Path(path)
    if path.suffix != ".msgpack":
        path = path.with_name(path.name + ".msgpack")
    normalizer, policy = params[0], params[1]
    blob = {"meta": json.dumps({**meta, "kind": "brax_ppo"}),
            "normalizer": serialization.to_state_dict(jax.device_get(normalizer)),
            "policy": serialization.to_state_dict(jax.device_get(policy))}
    from diffcell.runs import atomic_write_bytes

    atomic_write_bytes(path, serialization.msgpack_serialize(blob))
    return path


def read_brax_blob(path: Path) -> dict:
    from flax import serialization

    try:
        blob = serialization.msgpack_restore(path.read_bytes())
        meta = json.loads(blob["meta"])
        _check_meta(path, meta)
        return {**blob, "meta": meta}
    except PolicyError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise PolicyError(f"{path}: corrupt or unreadable Brax policy file ({type(exc).__name__}: {exc})") from None


def brax_templates(meta: dict):
    """Empty (normalizer, policy, value) parameter pytrees of the network config."""
    from brax.training.acme import running_statistics, specs

    nets = brax_networks(meta)
    key = jax.random.PRNGKey(0)
    k1, k2 = jax.random.split(key)
    normalizer = running_statistics.init_state(specs.Array((meta["obs_size"],), jnp.dtype("float32")))
    return nets, normalizer, nets.policy_network.init(k1), nets.value_network.init(k2)


def _load_brax(path: Path) -> LearnedPolicy:
    from flax import serialization

    blob = read_brax_blob(path)
    meta = blob["meta"]
    try:
        nets, norm_t, pol_t, _ = brax_templates(meta)
        normalizer = serialization.from_state_dict(norm_t, blob["normalizer"])
        policy = serialization.from_state_dict(pol_t, blob["policy"])
    except (KeyError, ValueError, TypeError) as exc:
        raise PolicyError(f"{path}: Brax policy does not match its network config ({exc})") from None
    from brax.training.agents.ppo import networks as ppo_networks

    make_policy = ppo_networks.make_inference_fn(nets)
    key = jax.random.PRNGKey(0)

    def apply(p, obs):
        act, _ = make_policy(p, deterministic=True)(obs, key)
        return act

    params = jax.tree_util.tree_map(jnp.asarray, (normalizer, policy))
    return LearnedPolicy("brax_ppo", str(path), meta, params, apply)


# ---------------------------------------------------------------------- loading and hooks


def load_policy(ref: str, env_id: str | None = None) -> LearnedPolicy:
    """The policy a ``--controller`` value names (path or ``policy:NAME``).

    Raises:
      PolicyError: missing, corrupt, unknown kind, or (``env_id`` given) for another env.
    """
    path = _resolve(ref)
    if path.suffix == ".zip":
        pol = _load_sb3(path)
    elif path.suffix == ".msgpack":
        pol = _load_brax(path)
    else:
        raise PolicyError(f"{path}: unknown policy file type (expected .zip for SB3, .msgpack for Brax)")
    for key in ("env_id", "obs_size", "action_size"):
        if key not in pol.meta:
            raise PolicyError(f"{path}: policy record lacks {key!r}")
    if env_id is not None:
        pol.check_env(env_id)
    return pol


def drilling_controller(policy: LearnedPolicy):
    """Hook of :mod:`diffcell.jobs.drilling_evaluate`: (env-config overrides, init, apply) with
    ``apply(state, obs) -> (action, state)`` (the learned actor is memoryless; in residual mode
    the env itself adds the classical controller, hence the overrides)."""
    task = policy.task()
    shift, scale = jnp.asarray(task.obs_shift), jnp.asarray(task.obs_scale)
    overrides = ({"residual": True, "residual_scale": policy.residual_scale}
                 if policy.residual_scale is not None else {})

    def init(batch=()):
        return jnp.zeros(batch, jnp.float32)

    def apply(state, obs):
        a = policy.act(((obs - shift) / scale).astype(jnp.float32))
        return a.astype(obs.dtype), state

    return overrides, init, apply


def thermal_policy(policy: LearnedPolicy, classical):
    """Hook of :mod:`diffcell.jobs.thermal_evaluate`: ``obs -> action``; in residual mode on top
    of ``classical`` (the evaluation's classical law, ``obs -> action``)."""
    task = policy.task()
    shift, scale = jnp.asarray(task.obs_shift), jnp.asarray(task.obs_scale)
    s = policy.residual_scale
    base = classical if s is not None else None

    def act(obs):
        a = policy.act(((obs - shift) / scale).astype(jnp.float32)).astype(obs.dtype)
        if base is None:
            return a
        return jnp.clip(base(obs) + s * jnp.clip(a, -1.0, 1.0), -1.0, 1.0)

    return act
