"""Policy checkpoints: one `.npz` file, loaded without pickle.

Contents: `format` and `version`, the architecture spec, observation shape, quantization
settings and training config (JSON strings), the git commit of the code that wrote it, and
every float master weight as `param/<layer>.<W|b>`, and, for a policy learned on a device,
`weight_scales`: (layer, scale) rows, the scales its int8 codes were held with
(`Network.weight_scales`). Writes are atomic (temp file + rename).
"""

from __future__ import annotations

import json
import subprocess
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.hw.quant import scale_rows, scales_of_rows
from berry_edge.nn.network import Network
from berry_edge.runio import arrays_under, atomic_path

FORMAT = "berry-edge-policy"
VERSION = 1
_META = ("format", "version", "arch", "obs_shape", "quant", "train_config", "git_commit")


def git_commit() -> str:
    """The commit of the checkout this package runs from, or 'unknown'."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5, check=True)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass
class Checkpoint:
    """A loaded checkpoint: the network with its master weights and the metadata."""

    network: Network
    quant: dict[str, Any] = field(default_factory=dict)
    train_config: dict[str, Any] = field(default_factory=dict)
    git_commit: str = "unknown"


def save_checkpoint(path: str | Path, network: Network, quant: Mapping[str, Any] | None = None,
                    train_config: Mapping[str, Any] | None = None,
                    weight_scales: Mapping[int, float] | None = None) -> Path:
    """Writes `network` (float master weights and architecture) with its metadata and the
    per-layer scales its codes are to be written with: `weight_scales`, else the network's
    own `weight_scales` (a policy loaded from a learned file and not re-quantized since),
    else none (the masters' own scales)."""
    path = Path(path)
    if path.suffix != ".npz":
        raise BerryError(f"checkpoint file must end in .npz: {path}")
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT), "version": np.array(VERSION),
        "arch": np.array(json.dumps(network.arch)),
        "obs_shape": np.array(json.dumps(network.arch["obs"])),
        "quant": np.array(json.dumps(dict(quant or {}))),
        "train_config": np.array(json.dumps(dict(train_config or {}))),
        "git_commit": np.array(git_commit()),
    }
    arrays.update({f"param/{k}": v for k, v in network.params().items()})
    scales = weight_scales if weight_scales is not None else network.weight_scales
    if scales is not None:
        arrays["weight_scales"] = _weight_scales_rows(path, scales, network)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".npz") as tmp:
        np.savez(tmp, **arrays)
    return path


def _describe(value: np.ndarray) -> str:
    """A metadata field for a one-line message, however damaged."""
    if value.ndim == 0:
        return repr(value.item())[:60]
    return f"<{value.dtype} array of shape {value.shape}>"


def _weight_scales_rows(path: Path, scales: Mapping[int, float], network: Network
                        ) -> np.ndarray:
    """`scales` as the file's (layer, scale) rows, checked as a load would check them."""
    rows = scale_rows(scales)
    _weight_scales(path, rows, network)
    return rows


def _weight_scales(path: Path, rows: np.ndarray, network: Network) -> dict[int, float]:
    """The (layer, scale) rows of a checkpoint: one positive finite scale per
    matrix-product layer of the architecture."""
    layers = network.gemm_layers()
    ok = (rows.dtype.kind == "f" and rows.shape == (len(layers), 2)
          and np.isfinite(rows).all() and (rows[:, 1] > 0).all()
          and sorted(rows[:, 0].tolist()) == layers)
    if not ok:
        raise BerryError(f"{path}: corrupt weight_scales (expected one positive scale per "
                         f"matrix-product layer {layers}, got {_describe(rows)})")
    return scales_of_rows(rows)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Reads a checkpoint; a missing, corrupt or mismatched file is a `BerryError`."""
    path = Path(path)
    if path.is_dir():
        raise BerryError(f"{path} is a directory, not a .npz checkpoint")
    if not path.is_file():
        raise BerryError(f"checkpoint file not found: {path}")
    if not zipfile.is_zipfile(path):
        raise BerryError(f"{path}: not a readable .npz checkpoint: not a zip archive (a "
                         "policy file is the .npz archive that berry-edge train or learn "
                         "writes)")
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise BerryError(f"{path}: not a readable .npz checkpoint ({exc})") from exc
    missing = [k for k in _META if k not in contents]
    if missing:
        raise BerryError(f"{path}: not a berry-edge policy (missing {', '.join(missing)})")
    if str(contents["format"]) != FORMAT or str(contents["version"]) != str(VERSION):
        raise BerryError(f"{path}: unsupported checkpoint format "
                         f"{_describe(contents['format'])} v{_describe(contents['version'])} "
                         f"(expected {FORMAT} v{VERSION})")
    try:
        meta = {k: json.loads(str(contents[k])) for k in ("arch", "obs_shape", "quant",
                                                           "train_config")}
    except json.JSONDecodeError as exc:
        raise BerryError(f"{path}: corrupt metadata ({exc})") from exc
    if not all(isinstance(meta[k], dict) for k in ("arch", "quant", "train_config")):
        raise BerryError(f"{path}: corrupt metadata (arch, quant and train_config must be "
                         "JSON objects)")
    if meta["obs_shape"] != meta["arch"].get("obs"):
        raise BerryError(f"{path}: observation shape does not match the architecture")
    params = arrays_under(contents, "param/")
    try:
        network = Network(meta["arch"], seed=None)
        network.set_params(params)
        finite = all(np.isfinite(v).all() for v in params.values())
    except BerryError as exc:
        raise BerryError(f"{path}: {exc}") from exc
    except (KeyError, IndexError, TypeError, ValueError) as exc:  # a damaged architecture
        raise BerryError(f"{path}: corrupt architecture or weights ({exc!r})") from None
    if not finite:
        raise BerryError(f"{path}: weights contain NaN or infinity")
    if "weight_scales" in contents:
        network.weight_scales = _weight_scales(path, contents["weight_scales"], network)
    return Checkpoint(network, meta["quant"], meta["train_config"], str(contents["git_commit"]))
