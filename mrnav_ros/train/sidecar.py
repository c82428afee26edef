"""Model and sidecar that vouch for each other: stamping an exported ONNX file (no torch).

Used by :mod:`mrnav_ros.train.export` after every export, by ``mrnav-export --restamp`` for
models exported before sidecar format version 2, and by the tests' hand-built models. The
check is :meth:`mrnav_ros.runtime.policy.OnnxPolicy.load`'s.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mrnav_ros.core.observation import action_description, observation_description
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.runtime.policy import (
    FORMAT_VERSION,
    SIDECAR_DIGEST_KEY,
    file_sha256,
    sidecar_digest,
    sidecar_path,
)

__all__ = ["restamp", "stamp"]


def stamp(onnx_path: str | Path, sidecar: dict[str, Any]) -> Path:
    """Make the model and its sidecar vouch for each other, and write both atomically.

    The sidecar's digest (:func:`runtime.policy.sidecar_digest`, which leaves out
    ``onnx_sha256``) goes into the ONNX file's metadata under
    :data:`runtime.policy.SIDECAR_DIGEST_KEY`; then the sidecar records the sha256 of that
    ONNX file. Editing either file breaks the check the other one makes at load.
    """
    import onnx

    onnx_path = Path(onnx_path)
    # A sidecar that describes the teammate mask (``team_sizes``) is of the current version;
    # one without is a single-input model of version 2 (hand-built test models, restamps).
    version = FORMAT_VERSION if "team_sizes" in sidecar else 2
    sidecar = {**sidecar, "format_version": version}
    sidecar.pop("onnx_sha256", None)
    model = onnx.load(str(onnx_path))
    kept = [p for p in model.metadata_props if p.key != SIDECAR_DIGEST_KEY]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    entry = model.metadata_props.add()
    entry.key, entry.value = SIDECAR_DIGEST_KEY, sidecar_digest(sidecar)
    tmp = onnx_path.with_name(onnx_path.name + ".tmp")
    onnx.save(model, str(tmp))
    os.replace(tmp, onnx_path)
    sidecar["onnx_sha256"] = file_sha256(onnx_path)
    side = sidecar_path(onnx_path)
    tmp_side = side.with_name(side.name + ".tmp")
    tmp_side.write_text(json.dumps(sidecar, indent=2, sort_keys=True) + "\n")
    os.replace(tmp_side, side)
    return onnx_path


def restamp(onnx_path: str | Path) -> Path:
    """Re-stamp a model exported before sidecars were digested (``mrnav-export --restamp``).

    The sidecar's content is kept as it is (trust it before you restamp); its observation and
    action descriptions must already be this package's.
    """
    onnx_path = Path(onnx_path)
    sidecar = json.loads(sidecar_path(onnx_path).read_text())
    if sidecar.get("onnx_sha256") != file_sha256(onnx_path):
        raise ValueError(f"{onnx_path}: sha256 does not match its sidecar; not restamping")
    spec = TeamSpec.from_dict(sidecar["team_spec"], source=str(onnx_path))
    for key, want in (("obs", observation_description(spec)),
                      ("action", action_description(spec))):
        if sidecar.get(key) != want:
            raise ValueError(f"{onnx_path}: the sidecar's {key} description is not this "
                             f"package's; re-export the model instead")
    return stamp(onnx_path, sidecar)
