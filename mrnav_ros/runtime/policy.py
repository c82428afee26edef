"""Robot-side policy: load an exported ONNX model, check it against the team spec, act.

numpy + onnxruntime only (no torch, no numba): this is what the policy node runs on a robot.

A model is two files side by side: ``<name>.onnx`` (input ``"obs"`` ``(B, obs_dim)`` float32 raw
SI observations, output ``"action"`` ``(B, 2)`` = the Gaussian mean, body frame [m/s],
*unclipped*) and the sidecar ``<name>.json`` written by ``mrnav-export``
(:mod:`mrnav_ros.train.export`). :meth:`OnnxPolicy.load` refuses a model (``ModelError``, with a
message saying what differs) when the sidecar is missing or of another format version, the
.onnx file's sha256 differs from the sidecar's, any team-spec field that changes the
observation or action (:data:`SPEC_FIELDS_CHECKED`) differs from the robot's spec, or the ONNX
input width is not ``obs_dim``. :meth:`OnnxPolicy.act` norm-clips the output to ``v_max`` with
``core.observation.clip_action`` (the same function the simulator applies in training) and
never returns NaN: a non-finite output row becomes a zero command and is flagged in
:attr:`OnnxPolicy.last_nonfinite`.

If the sidecar records a lidar safety filter (``safety_filter``: the model was trained
behind :class:`mrnav_ros.core.safety.SafetyFilter`), :meth:`OnnxPolicy.act` applies it after
the clip by default; ``OnnxPolicy.load(..., safety=...)`` turns it off or sets another one.
Likewise a recorded stall escape (``stall_escape``, :mod:`mrnav_ros.core.escape`) becomes
:attr:`OnnxPolicy.escape`, which the callers that know the team's positions (the policy node,
the evaluator) run; ``load(..., escape=...)`` overrides it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.escape import EscapeConfig, EscapeConfigError, resolve_escape
from mrnav_ros.core.observation import action_description, clip_action, observation_description
from mrnav_ros.core.safety import SafetyFilter, SafetyFilterError, resolve_safety
from mrnav_ros.core.spec import SPEC_FIELDS_CHECKED, TeamSpec, spec_differences

SIDECAR_FORMAT = "mrnav_ros.policy"
"""Value of the sidecar's ``format`` key."""
FORMAT_VERSION = 2
"""Sidecar format version this loader reads (and ``mrnav-export`` writes). Version 2 added the
mutual check of model and sidecar (:data:`SIDECAR_DIGEST_KEY`); ``mrnav-export --restamp``
brings a version-1 model up to date."""
SIDECAR_DIGEST_KEY = "mrnav_sidecar_sha256"
"""ONNX metadata key holding :func:`sidecar_digest` of the model's sidecar."""
INPUT_NAME = "obs"
"""Name of the ONNX graph's input."""
OUTPUT_NAME = "action"
"""Name of the ONNX graph's output."""


class ModelError(RuntimeError):
    """The model files are missing, corrupt or do not match the robot's team spec."""


def sidecar_path(onnx_path: str | Path) -> Path:
    """The JSON sidecar that belongs to ``onnx_path`` (same name, ``.json`` suffix)."""
    return Path(onnx_path).with_suffix(".json")


def _short(value: Any, width: int = 80) -> str:
    """``repr(value)``, cut to ``width`` characters for an error message."""
    text = repr(value)
    return text if len(text) <= width else text[:width - 3] + "..."


def sidecar_digest(sidecar: dict[str, Any]) -> str:
    """sha256 of the sidecar's canonical JSON, leaving out ``onnx_sha256``.

    The ONNX file carries this digest in its metadata and the sidecar carries the ONNX file's
    sha256, so each file vouches for the other (the sidecar's own field is left out, or the
    two would depend on each other).
    """
    body = {k: v for k, v in sidecar.items() if k != "onnx_sha256"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class OnnxPolicy:
    """The robot-level policy's deterministic mean, run by onnxruntime on one CPU thread."""

    def __init__(self, session: Any, sidecar: dict[str, Any], spec: TeamSpec, path: Path,
                 spec_differences_ignored: list[str],
                 safety: SafetyFilter | None = None,
                 escape: EscapeConfig | None = None) -> None:
        """Use :meth:`load`; this only stores an already checked session."""
        self._session = session
        self.sidecar = sidecar
        """The parsed JSON sidecar (training command, git revision, steps, spec...)."""
        self.spec = spec
        self.path = path
        self.obs_dim = spec.obs_dim
        self.v_max = float(spec.v_max)
        self.spec_differences_ignored = spec_differences_ignored
        """Differences in team-spec fields that do not affect observation or action."""
        self.last_nonfinite = np.zeros(0, dtype=bool)
        """Per row of the last :meth:`act` call: the network gave NaN/inf (zero was returned)."""
        self.safety = safety
        """The lidar safety filter :meth:`act` applies after the clip (None: off)."""
        self.escape = escape
        """The stall escape for the team around this policy (None: off). :meth:`act` does not
        run it: it needs the team's positions, which only the caller has."""

    @classmethod
    def load(cls, path_onnx: str | Path, spec: TeamSpec,
             safety: str | SafetyFilter | None = "model",
             escape: str | EscapeConfig | None = "model") -> "OnnxPolicy":
        """Load and check ``path_onnx`` and its sidecar against ``spec``; ``ModelError`` if bad.

        ``safety``: ``"model"`` applies the safety filter the sidecar records (none if it
        records none), ``None`` none, a :class:`SafetyFilter` that one. ``escape`` chooses
        :attr:`escape` the same way from the sidecar's ``stall_escape``.
        """
        path = Path(path_onnx)
        if not path.is_file():
            raise ModelError(f"{path}: model file not found")
        side = sidecar_path(path)
        if not side.is_file():
            raise ModelError(f"{path}: sidecar {side.name} not found next to the model "
                             f"(export models with mrnav-export)")
        try:
            sidecar = json.loads(side.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ModelError(f"{side}: not a readable JSON sidecar ({exc})") from None
        if not isinstance(sidecar, dict) or sidecar.get("format") != SIDECAR_FORMAT:
            raise ModelError(f"{side}: not an {SIDECAR_FORMAT} sidecar")
        version = sidecar.get("format_version")
        if version != FORMAT_VERSION:
            raise ModelError(f"{side}: format_version {version!r}, this loader reads "
                             f"{FORMAT_VERSION}")
        want_sha, got_sha = sidecar.get("onnx_sha256"), file_sha256(path)
        if want_sha != got_sha:
            raise ModelError(f"{path}: sha256 {got_sha} does not match the sidecar's {want_sha} "
                             f"(file corrupt, replaced or paired with the wrong sidecar)")
        trained = sidecar.get("team_spec")
        if not isinstance(trained, dict):
            raise ModelError(f"{side}: no team_spec")
        diffs = spec_differences(trained, spec, SPEC_FIELDS_CHECKED)
        if diffs:
            raise ModelError(f"{path}: trained for a different team spec: " + "; ".join(diffs))
        ignored = spec_differences(
            trained, spec, tuple(k for k in spec.to_dict() if k not in SPEC_FIELDS_CHECKED))
        obs = sidecar.get("obs")
        obs_dim = obs.get("obs_dim") if isinstance(obs, dict) else None
        if obs_dim != spec.obs_dim:
            raise ModelError(f"{side}: obs_dim {obs_dim!r}, robot spec gives {spec.obs_dim}")
        for key, want in (("obs", observation_description(spec)),
                          ("action", action_description(spec))):
            got = sidecar.get(key)
            got = got if isinstance(got, dict) else {}
            differ = sorted(k for k in set(want) | set(got) if got.get(k) != want.get(k))
            if differ:
                detail = "; ".join(f"{k}: sidecar {_short(got.get(k))}, runtime "
                                   f"{_short(want.get(k))}" for k in differ[:3])
                raise ModelError(f"{side}: the model's {key} is not the one this runtime "
                                 f"builds ({detail})")
        session = cls._session_for(path)
        inputs, outputs = session.get_inputs(), session.get_outputs()
        if len(inputs) != 1 or inputs[0].name != INPUT_NAME or len(outputs) != 1 \
                or outputs[0].name != OUTPUT_NAME:
            raise ModelError(f"{path}: expected one input {INPUT_NAME!r} and one output "
                             f"{OUTPUT_NAME!r}, got {[i.name for i in inputs]} -> "
                             f"{[o.name for o in outputs]}")
        shape = inputs[0].shape
        if len(shape) != 2 or shape[1] != spec.obs_dim:
            raise ModelError(f"{path}: ONNX input shape {shape}, expected (batch, "
                             f"{spec.obs_dim})")
        if inputs[0].type != "tensor(float)":
            raise ModelError(f"{path}: ONNX input type {inputs[0].type}, expected float32")
        out_shape = outputs[0].shape
        if len(out_shape) != 2 or out_shape[1] != 2:
            raise ModelError(f"{path}: ONNX output shape {out_shape}, expected (batch, 2)")
        digest = session.get_modelmeta().custom_metadata_map.get(SIDECAR_DIGEST_KEY)
        if digest != sidecar_digest(sidecar):
            raise ModelError(f"{side}: does not match the sidecar {path.name} was exported with "
                             f"(the sidecar was edited, or belongs to another export); "
                             f"re-export the model")
        try:
            chosen = resolve_safety(safety, sidecar.get("safety_filter"))
        except SafetyFilterError as exc:
            raise ModelError(f"{side}: {exc}") from None
        try:
            escape_chosen = resolve_escape(escape, sidecar.get("stall_escape"))
        except EscapeConfigError as exc:
            raise ModelError(f"{side}: {exc}") from None
        return cls(session, sidecar, spec, path, ignored, chosen, escape_chosen)

    @staticmethod
    def _session_for(path: Path) -> Any:
        """An onnxruntime CPU session with one intra-op and one inter-op thread."""
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            return ort.InferenceSession(str(path), sess_options=options,
                                        providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises several unrelated exception types
            raise ModelError(f"{path}: onnxruntime cannot load the model: {exc}") from None

    def act(self, obs: Any) -> np.ndarray:
        """Actions float32 ``(2,)`` or ``(B, 2)`` [m/s, body frame], norm-clipped to v_max.

        ``obs`` is one raw SI observation ``(obs_dim,)`` or a batch ``(B, obs_dim)``. Rows whose
        network output is not finite become zero and are flagged in :attr:`last_nonfinite`.
        """
        x = np.asarray(obs)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_dim or x.dtype.kind not in "fiu":
            raise ValueError(f"obs must be numeric of shape ({self.obs_dim},) or "
                             f"(B, {self.obs_dim}), got {x.shape} {x.dtype}")
        batch = np.ascontiguousarray(x.reshape(-1, self.obs_dim), dtype=np.float32)
        if batch.shape[0] == 0:
            self.last_nonfinite = np.zeros(0, dtype=bool)
            return np.zeros((0, 2), dtype=np.float32)
        raw = np.asarray(self._session.run([OUTPUT_NAME], {INPUT_NAME: batch})[0],
                         dtype=np.float32)
        self.last_nonfinite = ~np.isfinite(raw).all(axis=-1)
        action = clip_action(raw, self.v_max).astype(np.float32, copy=False)
        if self.safety is not None:
            action = self.safety.apply(action, batch, self.spec)
        return action[0] if x.ndim == 1 else action
