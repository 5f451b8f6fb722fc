"""Bring your own policy: a Stable-Baselines3 zip or a PyTorch state_dict as a policy file.

What is imported, and how (`import_policy`):

- an SB3 zip of a DQN (its Q-network) or of a PPO / A2C (its actor's logits; the greedy
  action is their argmax, as for Q-values), trained on `berry_edge/UavNav-v0`'s Dict
  observation: SB3's `CombinedExtractor` with the depth image's extractor (NatureCNN on a
  uint8 image, a Flatten on a float one) and a Flatten of the goal, then the MLP head;
- a plain `state_dict` (`torch.save(model.state_dict(), FILE)`) with a layer list naming
  the parameter-free layers and the order (`parse_layers`); the conv / linear layers take
  the file's `<prefix>.weight` / `<prefix>.bias` tensors in the file's order.

The network spec is derived from the model: from the module structure and its tensors'
shapes for a zip, from the tensors' shapes for a state_dict. A module or setting the
project's layer kinds cannot express (Tanh, LayerNorm, a dilated convolution, an MLP on the
goal) is refused with one line naming it, never approximated. The result is an ordinary
policy file of float master weights: every command deploys it as it deploys the shipped
policies, by post-training per-layer int8 quantization with rounding at the accelerator's
write-back (`Accelerator.load`), as the paper's classical DQN is deployed.

Observation preprocessing is folded into the weights: the project's networks receive the
depth as float in [0, 1] (`nav.env.decode_depth`, the float32 env), SB3 divides a uint8
image by 255 first (`normalize_images`), so what the first layer sees is the same and
nothing changes; a model that saw raw 0..255 codes (`normalize_images=False`, or a
state_dict with `depth_scale=255`) gets its first matrix product's depth columns scaled by
255. The remaining difference is the uint8 rounding of the depth, which the model saw and
the project's float env does not: at most 1/510 of the range, far under the int8 input
quantization's step (1/254 of a sample's range).

The import checks the float network against the model on a fixed batch (the first
observations of report missions) and refuses a mismatch; `int8_vs_float` flies the same
report missions with the model in float and with the int8 deployment, error-free, and gives
the paired difference of their success. torch and stable_baselines3 are imported here only,
inside the functions that need them: they are the optional extra `sb3`, never dependencies
of the rest of the package.
"""

from __future__ import annotations

import importlib
import pickle
import re
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from berry_edge.accelerator.device import Accelerator, QuantConfig
from berry_edge.accelerator.spec import FAULT_FREE
from berry_edge.constants import REPORT_SEED_BASE
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import on_board
from berry_edge.experiments.ondevice import paired_difference
from berry_edge.nav.env import UavNavEnv, decode_depth, encode_depth
from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.network import OUTPUT_KINDS, Network, Obs
from berry_edge.nn.policies import N_ACTIONS, OBS_SHAPE
from berry_edge.rl.rollout import fly_missions, stack
from berry_edge.stats import wilson

INPUT = "depth"
"""The observation the network's layers start from; the others are concatenated."""
CHECK_OBSERVATIONS = 16
"""Report missions whose first observation makes the fixed batch of the equivalence check."""
CHECK_TOLERANCE = 1e-4
"""Largest |float network - model| allowed on that batch, relative to the model's largest
output: float32 summation order differs between numpy and torch, a wrong layer (a stride, a
transposed weight) gives errors of the order of the outputs."""
REPORT_MISSIONS = 50
"""Report missions of `int8_vs_float` unless told (`policy import --missions`)."""

_LAYER_OPTIONS = {"conv2d": {"stride": 1, "padding": 0}, "maxpool2d": {"kernel": 2},
                  "concat": {"key": "goal"}, "relu": {}, "flatten": {}, "linear": {}}
_CONTAINERS = {"NatureCNN": ("cnn", "linear"), "FlattenExtractor": ("flatten",)}
"""SB3 feature extractors whose forward is their submodules in this order."""


@dataclass
class Imported:
    """An imported policy: the float network (the model's weights, preprocessing folded
    in), its source model as a function of a project observation batch (float depth in
    [0, 1]) returning its outputs, or None when the network is all there is (a state_dict),
    and what was imported."""

    network: Network
    reference: Callable[[Obs], np.ndarray] | None
    source: dict[str, Any]


def _require(module: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise BerryError(f"importing a policy needs {module} ({exc}); install the extra: "
                         "pip install torch --index-url https://download.pytorch.org/whl/cpu "
                         "&& pip install '.[sb3]'") from None


def _array(tensor: Any) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float32)


# -- layers -------------------------------------------------------------------------------

Layer = tuple[dict[str, Any], dict[str, np.ndarray]]
"""A layer spec of `nn.network` and its parameters {"W", "b"} (empty if it has none)."""


def _gemm(spec: dict[str, Any], weight: Any, bias: Any) -> Layer:
    w = _array(weight)
    b = np.zeros(w.shape[0], np.float32) if bias is None else _array(bias)
    return spec, {"W": w, "b": b}


def _pair(value: Any) -> int | None:
    """A torch size (int or pair) as one int if square, else None."""
    if isinstance(value, int):
        return value
    return int(value[0]) if len(value) == 2 and value[0] == value[1] else None


def _module_layers(module: Any, path: str) -> list[Layer]:
    """The project's layers of a torch module run in order: nn.Sequential and the SB3
    extractors of `_CONTAINERS` are walked; a module of another kind is refused."""
    nn = _require("torch.nn")
    kind = type(module).__name__
    if isinstance(module, nn.Sequential) or (
            kind in _CONTAINERS and type(module).__module__.startswith("stable_baselines3")):
        children = (module.named_children() if isinstance(module, nn.Sequential)
                    else ((name, getattr(module, name)) for name in _CONTAINERS[kind]))
        return [layer for name, child in children
                for layer in _module_layers(child, f"{path}.{name}")]
    if isinstance(module, nn.Identity):
        return []
    if isinstance(module, nn.ReLU):
        return [({"type": "relu"}, {})]
    if isinstance(module, nn.Flatten) and module.start_dim == 1 and module.end_dim == -1:
        return [({"type": "flatten"}, {})]
    if isinstance(module, nn.Linear):
        return [_gemm({"type": "linear", "out": module.out_features}, module.weight,
                      module.bias)]
    if isinstance(module, nn.Conv2d):
        kernel, stride = _pair(module.kernel_size), _pair(module.stride)
        padding = 0 if module.padding == "valid" else (
            None if isinstance(module.padding, str) else _pair(module.padding))
        if (None not in (kernel, stride, padding) and _pair(module.dilation) == 1
                and module.groups == 1 and module.padding_mode == "zeros"):
            return [_gemm({"type": "conv2d", "out": module.out_channels, "kernel": kernel,
                           "stride": stride, "padding": padding}, module.weight, module.bias)]
    if isinstance(module, nn.MaxPool2d):
        kernel = _pair(module.kernel_size)
        if (kernel is not None and _pair(module.stride) == kernel and _pair(module.padding) == 0
                and _pair(module.dilation) == 1 and not module.ceil_mode):
            return [({"type": "maxpool2d", "kernel": kernel}, {})]
    raise BerryError(f"unsupported layer {path}: {module} (the accelerator runs conv2d with a "
                     "square kernel, linear, relu, maxpool2d with stride = kernel, flatten "
                     "and the goal's concatenation)")


def parse_layers(text: str) -> list[dict[str, Any]]:
    """A state_dict's layer list: kinds separated by commas, options after colons, e.g.
    "conv2d:stride=4,relu,conv2d:stride=2:padding=1,relu,flatten,concat:key=goal,linear,
    relu,linear". Options (defaults): conv2d stride (1) and padding (0), maxpool2d kernel
    (2), concat key (goal); out and kernel sizes come from the tensors."""
    specs = []
    for item in text.split(","):
        kind, *options = item.strip().split(":")
        if kind not in _LAYER_OPTIONS:
            raise BerryError(f"--layers: unsupported layer {kind!r} (one of "
                             f"{', '.join(_LAYER_OPTIONS)})")
        spec: dict[str, Any] = {"type": kind, **_LAYER_OPTIONS[kind]}
        for option in options:
            name, _, value = option.partition("=")
            if name not in _LAYER_OPTIONS[kind] or not value:
                raise BerryError(f"--layers: {kind} takes "
                                 f"{', '.join(f'{k}=' for k in _LAYER_OPTIONS[kind]) or 'no'}"
                                 f" options, got {option!r}")
            spec[name] = value if name == "key" else _option_int(kind, name, value)
        specs.append(spec)
    return specs


def _option_int(kind: str, name: str, value: str) -> int:
    if not re.fullmatch(r"\d+", value):
        raise BerryError(f"--layers: {kind} {name} must be a whole number, got {value!r}")
    return int(value)


def _state_dict_layers(state: Mapping[str, Any], specs: list[dict[str, Any]]) -> list[Layer]:
    """The spec's layers with the conv / linear ones given the file's weights in order."""
    weights = [name[: -len(".weight")] for name in state if name.endswith(".weight")]
    odd = [p for p in weights if state[f"{p}.weight"].ndim not in (2, 4)]
    if odd:
        raise BerryError(f"unsupported layer {odd[0]}: its weight has shape "
                         f"{tuple(state[f'{odd[0]}.weight'].shape)}, not a conv2d's or a "
                         "linear's (a norm layer?)")
    used = {f"{p}.{k}" for p in weights for k in ("weight", "bias")}
    unused = [name for name in state if name not in used]
    if unused:
        raise BerryError(f"tensors of no conv2d / linear layer: {', '.join(unused[:4])} (a "
                         "layer the accelerator does not run, such as a norm?)")
    gemms = [s for s in specs if s["type"] in ("conv2d", "linear")]
    if len(gemms) != len(weights):
        raise BerryError(f"--layers lists {len(gemms)} conv2d / linear layers, the file has "
                         f"{len(weights)} weights ({', '.join(weights)})")
    prefixes = iter(weights)
    layers: list[Layer] = []
    for spec in specs:
        if spec["type"] not in ("conv2d", "linear"):
            layers.append((spec, {}))
            continue
        prefix = next(prefixes)
        w = state[f"{prefix}.weight"]
        if w.ndim != (4 if spec["type"] == "conv2d" else 2) or (
                w.ndim == 4 and w.shape[2] != w.shape[3]):
            raise BerryError(f"{prefix}.weight has shape {tuple(w.shape)}, not the weight of a "
                             f"{spec['type']}" + (" with a square kernel" if w.ndim == 4 else ""))
        spec = {**spec, "out": int(w.shape[0])}
        if spec["type"] == "conv2d":
            spec["kernel"] = int(w.shape[2])
        layers.append(_gemm(spec, w, state.get(f"{prefix}.bias")))
    return layers


# -- the network --------------------------------------------------------------------------

def _network(name: str, layers: list[Layer], outputs: str, depth_scale: float) -> Network:
    """The float32 network of `layers` on the env's observations, with a model's input
    scaling (what its first layer receives per unit of the project's depth) folded into the
    depth columns of the first matrix product."""
    arch = {"name": name, "input": INPUT, "obs": OBS_SHAPE, "outputs": outputs,
            "layers": [spec for spec, _ in layers]}
    try:
        net = Network(arch, seed=None)
        net.set_params({f"{i}.{k}": v for i, (_, params) in enumerate(layers)
                        for k, v in params.items()})
    except BerryError as exc:
        raise BerryError(f"the model's layers do not fit the env's observations {OBS_SHAPE}: "
                         f"{exc}") from None
    if net.n_outputs != N_ACTIONS:
        raise BerryError(f"the model has {net.n_outputs} outputs, the env {N_ACTIONS} actions")
    if depth_scale != 1:
        first = net.gemm_layers()[0]
        concat = [i for i, s in enumerate(arch["layers"][:first]) if s["type"] == "concat"]
        columns = net.shapes[concat[0]][0] if concat else None
        net.layers[first].params["W"].reshape(net.layers[first].params["W"].shape[0], -1)[
            :, :columns] *= np.float32(depth_scale)
    return net


def _check_equal(imported: Imported) -> float:
    """Max |float network - model| on the fixed batch, refused above CHECK_TOLERANCE."""
    if imported.reference is None:
        return 0.0
    env = UavNavEnv()
    obs = stack([env.reset(seed=REPORT_SEED_BASE + i)[0] for i in range(CHECK_OBSERVATIONS)])
    obs[INPUT] = decode_depth(encode_depth(obs[INPUT]))  # what a uint8 model sees, to the bit
    want = imported.reference(obs)
    got = imported.network.forward(obs)
    diff = float(np.abs(got - want).max())
    if diff > CHECK_TOLERANCE * max(1.0, float(np.abs(want).max())):
        raise BerryError(f"the imported network does not reproduce the model (max |diff| "
                         f"{diff:.3g} on {CHECK_OBSERVATIONS} observations): a module whose "
                         "forward is not its submodules in order?")
    return diff


# -- Stable-Baselines3 --------------------------------------------------------------------

def _sb3_policy(path: Path) -> Any:
    """The policy object of an SB3 zip, in eval mode on the CPU, without its algorithm."""
    _require("stable_baselines3")
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, params, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
        policy = data["policy_class"](data["observation_space"], data["action_space"],
                                      lambda _: 0.0, **data.get("policy_kwargs", {}))
        policy.load_state_dict(params["policy"])
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError,
            pickle.UnpicklingError) as exc:
        raise BerryError(f"{path}: not a loadable Stable-Baselines3 model "
                         f"({type(exc).__name__}: {str(exc)[:120]})") from None
    return policy.eval()


def _sb3_extractor(extractor: Any, space: Any) -> list[Layer]:
    """The layers of SB3's CombinedExtractor on the env's Dict observation: the depth's
    extractor, then a concat of each other key (its extractor a Flatten)."""
    if type(extractor).__name__ != "CombinedExtractor":
        raise BerryError(f"the model's features extractor is {type(extractor).__name__}, not "
                         "SB3's CombinedExtractor of the env's Dict observation")
    keys = list(extractor.extractors)
    if keys[:1] != [INPUT] or sorted(keys) != sorted(OBS_SHAPE) or list(space.spaces) != keys:
        raise BerryError(f"the model observes {keys}, the env {list(OBS_SHAPE)} (depth first)")
    layers = _module_layers(extractor.extractors[INPUT], f"extractors.{INPUT}")
    for key in keys[1:]:
        flat = _module_layers(extractor.extractors[key], f"extractors.{key}")
        if [s["type"] for s, _ in flat] != ["flatten"]:
            raise BerryError(f"unsupported extractor of '{key}': "
                             f"{type(extractor.extractors[key]).__name__} (only a Flatten of "
                             "it can join the network, as a concatenation)")
        layers.append(({"type": "concat", "key": key}, {}))
    return layers


def import_sb3(path: Path, name: str) -> Imported:
    """A DQN's Q-network or a PPO / A2C actor's logits from an SB3 zip (see the module)."""
    torch = _require("torch")
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.preprocessing import is_image_space
    from stable_baselines3.dqn.policies import DQNPolicy

    policy = _sb3_policy(path)
    space = policy.observation_space
    if not hasattr(space, "spaces"):
        raise BerryError(f"{path}: the model observes one {type(space).__name__} of shape "
                         f"{space.shape}, not the env's Dict (was the observation flattened?)")
    if getattr(policy.action_space, "n", None) != N_ACTIONS:
        raise BerryError(f"{path}: the model acts in {policy.action_space}, the env in "
                         f"Discrete({N_ACTIONS})")
    if isinstance(policy, DQNPolicy):
        outputs, extractor, head = "q_values", policy.q_net.features_extractor, policy.q_net.q_net
        modules = [(head, "q_net.q_net")]

        def model(obs: Any) -> Any:
            return policy.q_net(obs)
    elif isinstance(policy, ActorCriticPolicy):
        outputs, extractor = "logits", policy.pi_features_extractor
        modules = [(policy.mlp_extractor.policy_net, "mlp_extractor.policy_net"),
                   (policy.action_net, "action_net")]

        def model(obs: Any) -> Any:
            features = policy.extract_features(obs, policy.pi_features_extractor)
            return policy.action_net(policy.mlp_extractor.forward_actor(features))
    else:
        raise BerryError(f"{path}: unsupported policy {type(policy).__name__} (a DQN, PPO or "
                         "A2C policy can be imported)")
    layers = _sb3_extractor(extractor, space) + [
        layer for module, where in modules for layer in _module_layers(module, where)]
    depth = space[INPUT]
    raw_codes = depth.dtype == np.uint8 and not (
        policy.normalize_images and is_image_space(depth, check_channels=False))
    net = _network(name, layers, outputs, 255.0 if raw_codes else 1.0)

    def reference(obs: Obs) -> np.ndarray:
        """The model on the observation it would see: depth as uint8 codes on a uint8
        space (its own preprocessing then runs), as floats in [0, 1] otherwise."""
        given = {k: torch.as_tensor(encode_depth(v) if k == INPUT and depth.dtype == np.uint8
                                    else v).float() for k, v in obs.items()}
        with torch.no_grad():
            return model(given).numpy()

    source = {"format": "stable-baselines3", "policy_class": type(policy).__name__,
              "imported_with": f"stable-baselines3 {_require('stable_baselines3').__version__}",
              "depth_dtype": str(depth.dtype), "depth_scale_folded": 255 if raw_codes else 1}
    return Imported(net, reference, source)


def import_state_dict(path: Path, name: str, layers: str, outputs: str = "q_values",
                      depth_scale: float = 1.0) -> Imported:
    """A plain PyTorch state_dict with its layer list (`parse_layers`); `depth_scale` is
    what its first layer receives per unit of the project's depth (1: the depth in [0, 1];
    255: uint8 codes, not divided)."""
    torch = _require("torch")
    if outputs not in OUTPUT_KINDS:
        raise BerryError(f"--outputs must be one of {', '.join(OUTPUT_KINDS)}, got {outputs!r}")
    if depth_scale not in (1, 255):
        raise BerryError(f"--depth-scale must be 1 or 255, got {depth_scale:g}")
    specs = parse_layers(layers)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, ValueError, pickle.UnpicklingError) as exc:
        raise BerryError(f"{path}: not a file torch.load reads without unpickling code "
                         f"({type(exc).__name__}; save one with torch.save(model.state_dict(), "
                         "FILE))") from None
    if not isinstance(state, Mapping) or not all(torch.is_tensor(v) for v in state.values()):
        raise BerryError(f"{path}: not a state_dict (a mapping of names to tensors; save one "
                         "with torch.save(model.state_dict(), FILE))")
    net = _network(name, _state_dict_layers(state, specs), outputs, float(depth_scale))
    source = {"format": "torch-state-dict", "layers": layers, "depth_scale_folded": depth_scale,
              "torch_version": torch.__version__}
    return Imported(net, None, source)


def import_policy(path: str | Path, name: str, layers: str | None = None,
                  outputs: str = "q_values", depth_scale: float = 1.0) -> Imported:
    """An SB3 zip (recognised by its `data` member; `layers` must then be None) or a
    state_dict (`layers` required), checked against its model on a fixed batch."""
    path = Path(path)
    if not path.is_file():
        raise BerryError(f"model file not found: {path}")
    is_sb3 = False
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            is_sb3 = "data" in archive.namelist()  # a torch.save zip has archive/data.pkl
    if is_sb3 and (layers is not None or outputs != OUTPUT_KINDS[0] or depth_scale != 1):
        raise BerryError(f"{path} is a Stable-Baselines3 model: its layers, outputs and input "
                         "scaling come from the file (drop --layers, --outputs, --depth-scale)")
    if not is_sb3 and layers is None:
        raise BerryError(f"{path} is not a Stable-Baselines3 zip; for a PyTorch state_dict "
                         "give its layers with --layers (e.g. conv2d:stride=2,relu,flatten,"
                         "concat,linear)")
    imported = (import_sb3(path, name) if is_sb3
                else import_state_dict(path, name, layers or "", outputs, depth_scale))
    imported.source["file"] = path.name
    imported.source["max_abs_diff"] = _check_equal(imported)
    return imported


# -- deployment ---------------------------------------------------------------------------

def int8_vs_float(imported: Imported, missions: int = REPORT_MISSIONS, world: str = "medium",
                  uav: str = "crazyflie") -> dict[str, Any]:
    """The first `missions` report missions flown by the float model and by its int8
    deployment on an error-free accelerator: each success rate with its 95 % Wilson
    interval and their paired difference (int8 - float, in points, 95 % interval)."""
    if missions < 1:
        raise BerryError(f"--missions must be at least 1, got {missions}")
    net = imported.network
    acc = Accelerator.from_spec(FAULT_FREE, net, inference=True)
    compute = on_board(net)
    seeds = [REPORT_SEED_BASE + i for i in range(missions)]
    flown = {kind: fly_missions(q, lambda: UavNavEnv(world, uav, compute=compute), seeds)
             for kind, q in (("float", imported.reference or net.forward),
                             ("int8", acc.q_values))}
    report: dict[str, Any] = {"missions": missions, "world": world, "uav": uav,
                              "seeds": f"{REPORT_SEED_BASE} + i, i < {missions}"}
    for kind, infos in flown.items():
        wins = sum(int(i["success"]) for i in infos)
        low, high = wilson(wins, missions)
        report[f"{kind}_success"] = round(wins / missions, 4)
        report[f"{kind}_wilson95"] = [round(low, 4), round(high, 4)]
    paired = paired_difference(flown["int8"], flown["float"])
    report["int8_minus_float_points"] = paired["diff_points"]
    report["int8_minus_float_ci95_points"] = paired["ci95_points"]
    return report


def save_imported(imported: Imported, out: str | Path, report: Mapping[str, Any] | None
                  ) -> Path:
    """The policy file: float masters, the default quantization, and the import's record
    (source, check and int8-vs-float report) under train_config["imported"]."""
    record = {**imported.source, "outputs": imported.network.outputs,
              "int8_vs_float": dict(report) if report is not None else None}
    return save_checkpoint(out, imported.network, quant=QuantConfig().to_dict(),
                           train_config={"imported": record})
