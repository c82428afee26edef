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
the evaluator) run; ``load(..., escape=...)`` overrides it. A recorded command gain
(``command_gain``, :mod:`mrnav_ros.core.command_gain`) scales the output for the team's size
before the clip; ``load(..., gain=...)`` overrides it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.command_gain import (
    CommandGain,
    CommandGainError,
    gained_action,
    resolve_gain,
)
from mrnav_ros.core.escape import EscapeConfig, EscapeConfigError, resolve_escape
from mrnav_ros.core.observation import (
    action_description,
    observation_description,
    pad_teammates,
)
from mrnav_ros.core.safety import SafetyFilter, SafetyFilterError, interventions, resolve_safety
from mrnav_ros.core.spec import SPEC_FIELDS_CHECKED, TeamSpec, spec_differences

SIDECAR_FORMAT = "mrnav_ros.policy"
"""Value of the sidecar's ``format`` key."""
FORMAT_VERSION = 3
"""Sidecar format version ``mrnav-export`` writes. Version 2 added the mutual check of model
and sidecar (:data:`SIDECAR_DIGEST_KEY`; ``mrnav-export --restamp`` brings a version-1 model up
to date). Version 3 added the teammate mask (one model for a range of team sizes,
``team_sizes``) and the recurrent state (``state``)."""
READ_VERSIONS = (2, 3)
"""Sidecar format versions this loader reads: version-2 models load and act as before."""
SIDECAR_DIGEST_KEY = "mrnav_sidecar_sha256"
"""ONNX metadata key holding :func:`sidecar_digest` of the model's sidecar."""
INPUT_NAME = "obs"
"""Name of the ONNX graph's input."""
OUTPUT_NAME = "action"
"""Name of the ONNX graph's output."""
MASK_NAME = "mate_mask"
"""Name of the version-3 graph's teammate-mask input ``(B, max_team - 1)``."""
STATE_NAME = "h"
"""Name of a recurrent version-3 graph's state input ``(B, hidden)``."""
STATE_OUT_NAME = "h_out"
"""Name of a recurrent version-3 graph's next-state output ``(B, hidden)``."""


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
                 escape: EscapeConfig | None = None, gain: float = 1.0) -> None:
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
        self.last_intervened = np.zeros(0, dtype=bool)
        """Per row of the last :meth:`act` call: the safety filter changed the clipped command
        by more than ``core.safety.INTERVENTION`` (all False without a filter)."""
        self.safety = safety
        """The lidar safety filter :meth:`act` applies after the clip (None: off)."""
        self.escape = escape
        """The stall escape for the team around this policy (None: off). :meth:`act` does not
        run it: it needs the team's positions, which only the caller has."""
        self.gain = float(gain)
        """The command gain for this team (:mod:`mrnav_ros.core.command_gain`; 1: none), applied
        to the network's output before the clip and the filter."""
        self.format_version = 2
        """The sidecar's format version (3: teammate mask, and a state if recurrent)."""
        self.max_mates = spec.n_robots - 1
        """Teammate slots of the model's layout (its largest team less one)."""
        self.hidden_size = 0
        """Size of the recurrent state h (0: a reactive model)."""
        self.state: np.ndarray | None = None
        """The state :meth:`act` carries, one row per observation row (None: zeros next)."""

    @classmethod
    def load(cls, path_onnx: str | Path, spec: TeamSpec,
             safety: str | SafetyFilter | None = "model",
             escape: str | EscapeConfig | None = "model",
             gain: str | CommandGain | None = "model") -> "OnnxPolicy":
        """Load and check ``path_onnx`` and its sidecar against ``spec``; ``ModelError`` if bad.

        ``safety``: ``"model"`` applies the safety filter the sidecar records (none if it
        records none), ``None`` none, a :class:`SafetyFilter` that one. ``escape`` chooses
        :attr:`escape` the same way from the sidecar's ``stall_escape``, and ``gain``
        :attr:`gain` from its ``command_gain`` (None: gain 1), both for ``spec``'s team size.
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
        if version not in READ_VERSIONS:
            raise ModelError(f"{side}: format_version {version!r}, this loader reads "
                             f"{list(READ_VERSIONS)}")
        want_sha, got_sha = sidecar.get("onnx_sha256"), file_sha256(path)
        if want_sha != got_sha:
            raise ModelError(f"{path}: sha256 {got_sha} does not match the sidecar's {want_sha} "
                             f"(file corrupt, replaced or paired with the wrong sidecar)")
        trained = sidecar.get("team_spec")
        if not isinstance(trained, dict):
            raise ModelError(f"{side}: no team_spec")
        sizes = _team_sizes(sidecar, trained, side) if version >= 3 else None
        if sizes is not None and not sizes[0] <= spec.n_robots <= sizes[1]:
            raise ModelError(f"{path}: serves teams of {sizes[0]} to {sizes[1]} robots "
                             f"(team_sizes), this team has {spec.n_robots}")
        layout_spec = spec if sizes is None else dataclasses.replace(spec, n_robots=sizes[1])
        checked = SPEC_FIELDS_CHECKED if sizes is None else tuple(
            k for k in SPEC_FIELDS_CHECKED if k != "n_robots")
        diffs = spec_differences(trained, layout_spec, checked)
        if diffs:
            raise ModelError(f"{path}: trained for a different team spec: " + "; ".join(diffs))
        ignored = spec_differences(
            trained, spec, tuple(k for k in spec.to_dict() if k not in SPEC_FIELDS_CHECKED))
        obs = sidecar.get("obs")
        obs_dim = obs.get("obs_dim") if isinstance(obs, dict) else None
        if obs_dim != layout_spec.obs_dim:
            raise ModelError(f"{side}: obs_dim {obs_dim!r}, robot spec gives "
                             f"{layout_spec.obs_dim}")
        hidden = _state_size(sidecar, side) if version >= 3 else 0
        for key, want in (("obs", observation_description(layout_spec)),
                          ("action", action_description(layout_spec))):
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
        want_in = {INPUT_NAME: layout_spec.obs_dim}
        want_out = {OUTPUT_NAME: 2}
        if version >= 3:
            want_in[MASK_NAME] = layout_spec.n_robots - 1
        if hidden:
            want_in[STATE_NAME] = hidden
            want_out[STATE_OUT_NAME] = hidden
        for kind, got, want in (("input", inputs, want_in), ("output", outputs, want_out)):
            if sorted(x.name for x in got) != sorted(want):
                raise ModelError(f"{path}: expected ONNX {kind}s {sorted(want)}, got "
                                 f"{sorted(x.name for x in got)}")
            for x in got:
                if len(x.shape) != 2 or x.shape[1] != want[x.name]:
                    raise ModelError(f"{path}: ONNX {kind} {x.name!r} shape {x.shape}, "
                                     f"expected (batch, {want[x.name]})")
                if x.type != "tensor(float)":
                    raise ModelError(f"{path}: ONNX {kind} {x.name!r} type {x.type}, "
                                     f"expected float32")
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
            escape_chosen = resolve_escape(escape, sidecar.get("stall_escape"), spec.n_robots)
        except EscapeConfigError as exc:
            raise ModelError(f"{side}: {exc}") from None
        try:
            gain_chosen = resolve_gain(gain, sidecar.get("command_gain"), spec.n_robots)
        except CommandGainError as exc:
            raise ModelError(f"{side}: {exc}") from None
        policy = cls(session, sidecar, spec, path, ignored, chosen, escape_chosen, gain_chosen)
        policy.format_version = int(version)
        policy.max_mates = layout_spec.n_robots - 1
        policy.hidden_size = hidden
        return policy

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

    @property
    def recurrent(self) -> bool:
        """Whether the model carries a state between steps."""
        return self.hidden_size > 0

    def initial_state(self, rows: int = 1) -> np.ndarray:
        """The state at the start of an episode: zeros ``(rows, hidden)`` (``(rows, 0)``)."""
        return np.zeros((int(rows), self.hidden_size), np.float32)

    def reset(self, rows: Any = None) -> None:
        """Start new episodes: zero the carried state (all rows, or the rows ``rows`` selects)."""
        if rows is None or self.state is None:
            self.state = None
        else:
            self.state[np.asarray(rows)] = 0.0

    def act(self, obs: Any, age: Any = 0.0, moving: Any = None) -> np.ndarray:
        """Actions float32 ``(2,)`` or ``(B, 2)`` [m/s, body frame], norm-clipped to v_max.

        ``obs`` is one raw SI observation ``(obs_dim,)`` or a batch ``(B, obs_dim)``. Rows whose
        network output is not finite become zero and are flagged in :attr:`last_nonfinite`.
        A recurrent model reads and advances :attr:`state` (one row per observation row;
        zeros after :meth:`reset` or when the batch size changes). ``age`` and ``moving``: how
        old the observation is and the velocity held meanwhile, for the safety filter
        (:meth:`mrnav_ros.core.safety.SafetyFilter.limits`; 0: as fresh).
        """
        x = np.asarray(obs)
        rows = 1 if x.ndim == 1 else (x.shape[0] if x.ndim == 2 else -1)
        if self.state is None or self.state.shape[0] != rows:
            self.state = self.initial_state(max(rows, 0))
        action, state = self.step(obs, self.state, age, moving)
        self.state = state
        return action

    def step(self, obs: Any, state: np.ndarray | None = None, age: Any = 0.0,
             moving: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(action, next state)`` from ``obs`` and an explicit ``state (B, hidden)``.

        The stateless form of :meth:`act`: the caller keeps the state (the policy node does,
        so that a tick that publishes zero does not advance it). ``state`` None means zeros;
        a reactive model's state is ``(B, 0)`` and comes back unchanged. ``age``, ``moving``:
        as in :meth:`act`.
        """
        x = np.asarray(obs)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_dim or x.dtype.kind not in "fiu":
            raise ValueError(f"obs must be numeric of shape ({self.obs_dim},) or "
                             f"(B, {self.obs_dim}), got {x.shape} {x.dtype}")
        batch = np.ascontiguousarray(x.reshape(-1, self.obs_dim), dtype=np.float32)
        n = batch.shape[0]
        h = self.initial_state(n) if state is None else np.ascontiguousarray(state, np.float32)
        if h.shape != (n, self.hidden_size):
            raise ValueError(f"state must have shape ({n}, {self.hidden_size}), got {h.shape}")
        if n == 0:
            self.last_nonfinite = np.zeros(0, dtype=bool)
            self.last_intervened = np.zeros(0, dtype=bool)
            return np.zeros((0, 2), dtype=np.float32), h
        feed = {INPUT_NAME: batch}
        if self.format_version >= 3:
            feed[INPUT_NAME], feed[MASK_NAME] = pad_teammates(batch, self.spec, self.max_mates)
        names = [OUTPUT_NAME]
        if self.recurrent:
            feed[STATE_NAME] = h
            names.append(STATE_OUT_NAME)
        out = self._session.run(names, feed)
        raw = np.asarray(out[0], dtype=np.float32)
        if self.recurrent:
            h_next = np.asarray(out[1], dtype=np.float32)
            # A state that turned non-finite would poison every later step: start it again.
            bad = ~np.isfinite(h_next).all(axis=-1)
            h_next[bad] = 0.0
        else:
            h_next = h
        self.last_nonfinite = ~np.isfinite(raw).all(axis=-1)
        action = gained_action(raw, self.gain, self.v_max).astype(np.float32, copy=False)
        if self.safety is not None:
            commanded = action
            if moving is not None:
                moving = np.asarray(moving, dtype=np.float64).reshape(-1, 2)
            action = self.safety.apply(action, batch, self.spec, age, moving)
            self.last_intervened = interventions(commanded, action)
        else:
            self.last_intervened = np.zeros(n, dtype=bool)
        return (action[0] if x.ndim == 1 else action), h_next


def _team_sizes(sidecar: dict[str, Any], trained: dict[str, Any], side: Path
                ) -> tuple[int, int]:
    """A version-3 sidecar's ``team_sizes`` ``[min, max]``, checked."""
    sizes = sidecar.get("team_sizes")
    if not (isinstance(sizes, list) and len(sizes) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in sizes)
            and 1 <= sizes[0] <= sizes[1]):
        raise ModelError(f"{side}: team_sizes must be [min, max] robots, got {_short(sizes)}")
    if trained.get("n_robots") != sizes[1]:
        raise ModelError(f"{side}: team_sizes {sizes} but team_spec.n_robots "
                         f"{trained.get('n_robots')!r} (the layout is the largest team's)")
    return sizes[0], sizes[1]


def _state_size(sidecar: dict[str, Any], side: Path) -> int:
    """A version-3 sidecar's recurrent state size (0: ``state`` null, a reactive model)."""
    state = sidecar.get("state")
    if state is None:
        return 0
    size = state.get("size") if isinstance(state, dict) else None
    if not (isinstance(size, int) and not isinstance(size, bool) and size >= 1):
        raise ModelError(f"{side}: state must be null or {{\"size\": H, ...}}, got "
                         f"{_short(state)}")
    return size
