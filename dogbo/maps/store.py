"""What feature maps and behaviour maps share: content keys, atomic files, shipped assets.

A map is keyed by a fingerprint of everything *declared* to determine its numbers (the compiled
model of the level, the controller's parameter box, the grid and episode, the simulator's and the
controller's version constants, the MuJoCo version, and for behaviour maps the pyribs version),
never by the text of source files: an edit that changes no number (a docstring, a moved module)
keeps every map valid, and a change of behaviour bumps :data:`dogbo.sim.SIMULATOR_VERSION` or the
controller's ``VERSION``. The shipped maps' bit-for-bit re-simulation test is the guard that a
change of behaviour without a bump is caught.

This module knows nothing of GPs or torch.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import mujoco
import numpy as np

import dogbo.sim
from dogbo.sim import gait
from dogbo.sim import robot as _robot
from dogbo.sim.controllers import registry
from dogbo.sim.controllers.params import ParamSpace

log = logging.getLogger("dogbo.maps.store")

SHIPPED_MAPS_DIR = "maps"  # under the package's assets
STATUSES = (gait.STATUS_WALKED, gait.STATUS_FELL, gait.STATUS_DIVERGED)  # stored status codes 0, 1, 2

#: what each fingerprint entry stands for, in a stale map's message
FINGERPRINT_LABELS = {
    "format": "the map file format",
    "spec": "the map spec",
    "model_sha256": "the robot model",
    "param_space": "the controller's parameter box",
    "simulator_version": "the simulator version (dogbo.sim.SIMULATOR_VERSION)",
    "controller_version": "the controller's version",
    "mujoco": "the MuJoCo version",
    "elites_version": "the behaviour map's algorithm version",
    "ribs": "the pyribs version",
}


def sha256(data: str | bytes) -> str:
    """Hex sha256 of ``data`` (text is UTF-8 encoded)."""
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()


def key_of(fingerprint: dict[str, Any]) -> str:
    """A map's key: the first 16 hex digits of the sha256 of its fingerprint's canonical JSON."""
    return sha256(json.dumps(fingerprint, sort_keys=True, separators=(",", ":")))[:16]


def model_hash(level: str) -> str:
    """sha256 of the MJCF of a fidelity level (``build_spec(level).to_xml()``)."""
    return sha256(_robot.build_spec(level).to_xml())


def space_dict(space: ParamSpace) -> dict[str, Any]:
    """A controller's parameter box as plain JSON data."""
    return {
        "controller": space.controller,
        "names": list(space.names),
        "units": list(space.units),
        "free": list(space.free),
        "lower": [float(v) for v in space.lower],
        "upper": [float(v) for v in space.upper],
        "nominal": [float(v) for v in space.nominal],
    }


def simulation_fingerprint(controller: str, level: str) -> dict[str, Any]:
    """The fingerprint entries that say which simulator a map's numbers came from."""
    return {
        "model_sha256": model_hash(level),
        "param_space": space_dict(registry.space(controller)),
        "simulator_version": dogbo.sim.SIMULATOR_VERSION,
        "controller_version": registry.version(controller),
        "mujoco": mujoco.__version__,
    }


def stale_reasons(then: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """What differs between a stored fingerprint and today's, one phrase per entry (empty: same)."""
    keys = list(now) + [k for k in then if k not in now]
    return [
        f"{FINGERPRINT_LABELS.get(k, k)} ({short(then.get(k))} -> {short(now.get(k))})"
        for k in keys
        if then.get(k) != now.get(k)
    ]


def short(v: Any) -> str:
    """A fingerprint entry for a message: hashes cut to 12 digits, anything else to 60 characters."""
    if isinstance(v, str) and len(v) == 64:
        return v[:12]
    s = v if isinstance(v, str) else json.dumps(v, sort_keys=True)
    return s if len(s) <= 60 else s[:57] + "..."


def check_finite(name: str, a: np.ndarray, where: str) -> None:
    """Raise ``ValueError`` naming column ``name`` and its first rows if ``a`` holds NaN or inf."""
    bad = ~np.isfinite(a)
    if bad.any():
        rows = np.flatnonzero(bad)
        more = ", ..." if rows.size > 5 else ""
        raise ValueError(
            f"map column {name!r} has {rows.size} NaN/inf value(s) (rows {', '.join(map(str, rows[:5]))}{more}){where}"
        )


def atomic_write(path: Path, write: Callable[[BinaryIO], Any]) -> None:
    """Write ``path`` via a temporary file in the same directory and ``os.replace``: a crash
    leaves either the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def json_bytes(obj: Any) -> bytes:
    """``obj`` as indented, key-sorted JSON text with a final newline."""
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def shipped_path(name: str) -> Path | None:
    """``assets/maps/<name>`` of the installed package, or None if it is not there."""
    try:
        path = _robot.asset_path(f"{SHIPPED_MAPS_DIR}/{name}")
    except FileNotFoundError:
        return None
    return path if path.is_file() else None


def shipped_of_key(name: str, key: str, load: Callable[[Path], Any], what: str = "map") -> Any | None:
    """The shipped ``assets/maps/<name>`` loaded with ``load`` if it is of content key ``key``, else
    None (not shipped, of another spec, or unusable here: then a warning says why). The sidecar's
    key is read first, so a shipped map of another spec is not read whole."""
    path = shipped_path(name)
    if path is None:
        return None
    side = path.with_suffix(".json")
    try:
        if side.is_file() and json.loads(side.read_text()).get("key") != key:
            return None
        data = load(path)
    except ValueError as err:  # e.g. a grid this scipy regenerates differently, or a broken sidecar
        log.warning("shipped %s %s is not usable here (%s); building %s", what, path, err, key)
        return None
    if getattr(data, "key", None) != key:
        return None
    log.info("%s %s is shipped: %s", what, key, path)
    return data
