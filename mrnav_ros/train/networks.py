"""The paper's policy and value networks (Lin et al., Sec. III-B, Figs. 4 and 5), in PyTorch.

Both networks take each robot's *raw SI* observation ``[o_v, o_g, o_m, o_e]``
(``mrnav_ros.core.observation``); the fixed input scaling lives inside the network, so the
exported ONNX graph contains it and the robot feeds its observation unchanged.

Observation feature extraction module (:class:`RobotEncoder`, the red/blue boxes of Figs. 4-5),
one robot's observation -> ``FEATURES`` features. First the input frame (``frame``, ours; the
default ``"goal"``): the observation is turned about the robot by the angle ``phi`` of the
team's goal ``o_g - (sum_k o_m^k) / N`` in the body frame, so that this goal lies along +x.
Every 2-vector ``v`` becomes ``R(-phi) v`` and beam ``j`` reads the range at body angle
``phi + j * spacing`` (linear interpolation between neighbouring beams, circularly); the
policy turns its output back by ``R(phi)``. The world looks the same in every direction, so
this makes the policy exactly equivariant to the robot's heading for turns by a multiple of
the beam spacing (and nearly so in between), instead of leaving that symmetry to be learned
from data. The robot's observation and the ONNX interface are unchanged: the turn is part of
the graph. ``frame="body"`` skips it (the paper's network, and checkpoints trained before it).
Then:

- lidar ``o_e / lidar_range`` (in [0, 1]) -> Conv1D(32, k5, s2)+ReLU -> Conv1D(32, k3, s2)+ReLU
  -> FC(256)+ReLU. The paper gives "two 1-D convolutional layers with ReLU"; the sizes are those
  of Long et al. 2018 ("Towards optimally decentralized multi-robot collision avoidance"), the
  lidar network this line of work builds on. The beams cover the full circle, so both
  convolutions pad *circularly* (beam n_beams-1 is the neighbour of beam 0): a return behind
  the robot looks the same whichever beam index it falls on.
- teammates: each relative position ``o_m^k / comm_range`` goes through ONE shared FC(64)+ReLU
  and the results are averaged over teammates (order-insensitive, paper Sec. III-B). With
  N = 1 there are no teammates and this part is a zero vector.
- goal: ``o_g / arena_size`` and ``log(1 + |o_g|)`` (3 numbers: direction and distance on a
  scale that stays informative both near the goal and across the arena), and the same two for
  the goal seen from the team's centroid, ``o_g - (sum_k o_m^k) / N`` (the robot's own relative
  position is 0). This derived input (ours; a fixed function of the observation, inside the
  graph) is what the team objective is about: the paper's goal is reached by the *centroid*.
  Without it the simplest policy the gradient finds first, every robot heading for ``o_g``,
  drives the three robots into one point and into each other; measured: after 300k
  team-steps the joint policy had learned to stand still (mean |a| 0.01 m/s, cos(a, goal) 0).
- velocity: ``o_v / v_max`` (2 numbers).
- the four parts are concatenated and pass FC(128)+ReLU.

Robot-level policy (:class:`RobotPolicy`): encoder -> linear(2) -> ``v_max *`` = the mean of a
Gaussian over the body-frame velocity command [m/s], with a learned state-independent
``log_std`` (paper: "the variance sigma is obtained during training"). Clipping the command to
``v_max`` by norm is done by the world (training) and by the runtime (deployment), both through
``core.observation.clip_action``; the network itself is unbounded.

Value function (:class:`TeamValue`): the same encoder shape, shared by all robots; with
``centralized=True`` (paper, joint PPO and MAPPO) the robots' features are averaged (so the value
is insensitive to robot order) and FC(128)+ReLU -> linear(1) gives one team value; with
``centralized=False`` (IPPO) the same head is applied to each robot's own features, giving one
value per robot from local observations only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from mrnav_ros.core.spec import TeamSpec

LIDAR_CHANNELS = (32, 32)
"""Output channels of the two lidar convolutions (Long et al. 2018)."""
LIDAR_KERNELS = (5, 3)
"""Kernel sizes of the two lidar convolutions (Long et al. 2018)."""
LIDAR_STRIDE = 2
"""Stride of both lidar convolutions (Long et al. 2018)."""
LIDAR_FC = 256
"""Width of the fully connected layer after the convolutions (Long et al. 2018)."""
MATE_FC = 64
"""Width of the shared teammate FC layer whose outputs are averaged (paper Sec. III-B)."""
FEATURES = 128
"""Width of the encoder output, i.e. of the layer after the concatenation."""
HEAD_HIDDEN = 128
"""Width of the value head's hidden layer (the paper's unshared "subsequent modules")."""
FRAMES = ("body", "goal")
"""Input frames of :class:`RobotEncoder`: ``body`` (the paper's: the observation as it comes)
and ``goal`` (ours: first rotated about the robot so that the team's goal lies along +x)."""
GOAL_FEATURES = 6
"""Goal features: o_g / arena_size (2), log(1 + |o_g|) (1), and the same for the goal seen from
the team centroid, o_g - sum(o_m) / N (3)."""


class ObsLayout(NamedTuple):
    """Where each part of one robot's observation vector lies (``core.observation`` layout)."""

    vel: slice
    goal: slice
    mates: slice
    lidar: slice
    obs_dim: int
    n_mates: int
    n_beams: int


def obs_layout(spec: TeamSpec) -> ObsLayout:
    """The observation layout of ``spec`` from ``core.observation.obs_slices`` (one definition)."""
    from mrnav_ros.core.observation import obs_slices

    raw = obs_slices(spec)
    parts = {}
    for name in ("vel", "goal", "mates", "lidar"):
        start, stop, step = raw[name].indices(spec.obs_dim)
        if step != 1:
            raise ValueError(f"obs_slices({name}) = {raw[name]} is not contiguous")
        parts[name] = slice(start, stop)
    layout = ObsLayout(
        **parts, obs_dim=spec.obs_dim, n_mates=spec.n_robots - 1, n_beams=spec.n_beams
    )
    sizes = {"vel": 2, "goal": 2, "mates": 2 * layout.n_mates, "lidar": layout.n_beams}
    for name, size in sizes.items():
        part = getattr(layout, name)
        if part.stop - part.start != size:
            raise ValueError(f"obs_slices({name}) = {part} does not have length {size}")
    return layout


def layer_init(layer: nn.Module, std: float = math.sqrt(2.0), bias: float = 0.0) -> nn.Module:
    """Orthogonal weights with gain ``std`` and constant bias (CleanRL / Engstrom et al. 2020)."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


def circular_windows(length: int, kernel: int, stride: int) -> torch.Tensor:
    """Index table ``(L_out, kernel)`` of a circularly padded (pad = kernel // 2) convolution.

    Row j lists the input positions under output j: ``(j * stride + k - kernel // 2) mod
    length``, so the window wraps around (beam n-1 neighbours beam 0).
    """
    pad = kernel // 2
    n_out = (length + 2 * pad - kernel) // stride + 1
    return (torch.arange(n_out)[:, None] * stride + torch.arange(kernel)[None, :] - pad) % length


def circular_conv1d(x: torch.Tensor, conv: nn.Conv1d, windows: torch.Tensor) -> torch.Tensor:
    """``conv``, circularly padded, on channels-last ``(B, L, C_in)`` -> ``(B, L', C_out)``.

    The same function as ``nn.Conv1d(padding=kernel // 2, padding_mode="circular")``, computed
    as a gather of the windows and one matrix product: on a CPU this is several times faster
    than the generic convolution for these tiny 1-D kernels, and it exports to ONNX as
    Gather + MatMul.
    """
    patches = x[:, windows, :].flatten(2)  # (B, L', K * C_in), kernel-major
    weight = conv.weight.permute(0, 2, 1).flatten(1)  # (C_out, K * C_in), same order
    return patches @ weight.t() + conv.bias


class RobotEncoder(nn.Module):
    """Observation feature extraction module: one raw SI observation -> ``FEATURES`` features."""

    def __init__(self, spec: TeamSpec, frame: str = "goal") -> None:
        """Build the layers and the fixed input scales for ``spec``'s observation layout.

        ``frame``: one of :data:`FRAMES` (see the module doc).
        """
        super().__init__()
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self.frame = frame
        self.layout = obs_layout(spec)
        lay = self.layout
        if not (lay.vel.start == 0 and lay.vel.stop == lay.goal.start
                and lay.goal.stop == lay.mates.start and lay.mates.stop == lay.lidar.start
                and lay.lidar.stop == lay.obs_dim):
            raise ValueError(f"RobotEncoder expects the layout [vel, goal, mates, lidar], "
                             f"got {lay}")
        self.register_buffer("beam_index", torch.arange(spec.n_beams, dtype=torch.float32),
                             persistent=False)
        self.register_buffer("beams_per_rad", torch.tensor(1.0 / spec.beam_spacing))
        self.register_buffer("lidar_scale", torch.tensor(1.0 / spec.lidar_range))
        self.register_buffer("vel_scale", torch.tensor(1.0 / spec.v_max))
        self.register_buffer("goal_scale", torch.tensor(1.0 / spec.arena_size))
        self.register_buffer("mate_scale", torch.tensor(1.0 / spec.comm_range))
        (c1, c2), (k1, k2) = LIDAR_CHANNELS, LIDAR_KERNELS
        self.conv1 = layer_init(nn.Conv1d(1, c1, k1, stride=LIDAR_STRIDE))
        self.conv2 = layer_init(nn.Conv1d(c1, c2, k2, stride=LIDAR_STRIDE))
        win1 = circular_windows(spec.n_beams, k1, LIDAR_STRIDE)
        win2 = circular_windows(len(win1), k2, LIDAR_STRIDE)
        self.register_buffer("windows1", win1, persistent=False)
        self.register_buffer("windows2", win2, persistent=False)
        self.lidar_fc = layer_init(nn.Linear(c2 * len(win2), LIDAR_FC))
        self.mate_fc = layer_init(nn.Linear(2, MATE_FC))
        self.fc = layer_init(nn.Linear(LIDAR_FC + MATE_FC + GOAL_FEATURES + 2, FEATURES))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001, ANN202
        """Accept state dicts written before the goal frame (no ``beams_per_rad``).

        The buffer is a constant of the spec, so the freshly built value is the right one.
        """
        key = prefix + "beams_per_rad"
        if key not in state_dict:
            state_dict[key] = self.beams_per_rad.detach().clone()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _goal_features(self, goal: torch.Tensor) -> torch.Tensor:
        """``(B, 2)`` goal vector -> ``(B, 3)``: scaled direction and log distance."""
        dist = torch.sqrt((goal * goal).sum(dim=-1, keepdim=True))
        return torch.cat([goal * self.goal_scale, torch.log1p(dist)], dim=-1)

    def team_goal(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, obs_dim) -> (B, 2)``: the goal seen from the team centroid, o_g - sum(o_m)/N.

        ``mask (B, n_mates)``: 1 for a teammate that exists, 0 for padding (a team smaller
        than the layout's); N is then the count of ones plus one.
        """
        goal = x[:, self.layout.goal]
        if self.layout.n_mates == 0:
            return goal
        rel = x[:, self.layout.mates].reshape(-1, self.layout.n_mates, 2)
        if mask is None:
            return goal - rel.sum(dim=1) / (self.layout.n_mates + 1)
        m = mask.unsqueeze(-1)
        return goal - (rel * m).sum(dim=1) / (m.sum(dim=1) + 1.0)

    def goal_frame(self, x: torch.Tensor, mask: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cos, sin)`` ``(B, 1)`` each of the angle from body +x to the team's goal.

        With the goal frame off (``frame="body"``), or where the team goal is the zero vector,
        the angle is 0.
        """
        if self.frame == "body":
            ones = x.new_ones(x.shape[0], 1)
            return ones, x.new_zeros(x.shape[0], 1)
        tg = self.team_goal(x, mask)
        norm = torch.sqrt((tg * tg).sum(dim=-1, keepdim=True))
        safe = norm > 1e-6
        denom = torch.where(safe, norm, torch.ones_like(norm))
        cos = torch.where(safe, tg[:, :1] / denom, torch.ones_like(norm))
        sin = torch.where(safe, tg[:, 1:] / denom, torch.zeros_like(norm))
        return cos, sin

    def to_goal_frame(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Observations ``(B, obs_dim)`` in the frame rotated by the angle ``(cos, sin)``.

        Every 2-vector ``v`` becomes ``R(-phi) v``; the lidar becomes the scan that a robot
        turned by ``phi`` would read, beam ``j`` taking the range at body angle ``phi + j *
        spacing``, linearly interpolated between the two neighbouring beams (circularly). A
        turn by a multiple of the beam spacing is an exact circular shift.
        """
        lay = self.layout
        n_vec = (lay.lidar.start - lay.vel.start) // 2  # vel, goal, mates are 2-vectors
        vec = x[:, lay.vel.start:lay.lidar.start].reshape(-1, n_vec, 2)
        c, s = cos.unsqueeze(-1), sin.unsqueeze(-1)  # (B, 1, 1)
        vx, vy = vec[..., :1], vec[..., 1:]
        rot = torch.cat([c * vx + s * vy, c * vy - s * vx], dim=-1).flatten(1)
        # Fractional beam index of body angle phi + j * spacing (atan2 via the half-angle form,
        # 2 atan(s / (1 + c)), which exports to ONNX as plain arithmetic and Atan).
        half = torch.where(c.squeeze(-1) > -0.999999,
                           torch.atan(s.squeeze(-1) / (1.0 + c.squeeze(-1)).clamp_min(1e-6)),
                           x.new_full((x.shape[0], 1), math.pi / 2))
        shift = 2.0 * half * self.beams_per_rad  # (B, 1), beams
        pos = self.beam_index + shift  # (B, n_beams)
        n = float(lay.n_beams)
        pos = pos - torch.floor(pos / n) * n  # in [0, n)
        lo = torch.floor(pos)
        frac = pos - lo
        lo_i = lo.long().clamp(0, lay.n_beams - 1)
        hi_i = torch.where(lo_i + 1 >= lay.n_beams, lo_i + 1 - lay.n_beams, lo_i + 1)
        scan = x[:, lay.lidar]
        turned = (1.0 - frac) * torch.gather(scan, 1, lo_i) + frac * torch.gather(scan, 1, hi_i)
        return torch.cat([rot, turned], dim=-1)  # the layout is [vel, goal, mates | lidar]

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Features ``(..., FEATURES)`` of observations ``(..., obs_dim)``."""
        return self.encode(obs, mask)[0]

    def encode(self, obs: torch.Tensor, mask: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Features ``(..., FEATURES)`` and the goal frame ``(cos, sin)`` ``(..., 1)`` each.

        With ``frame="goal"`` the features describe the observation turned into the goal frame
        (:meth:`to_goal_frame`); the caller turns vectors it derives back by ``(cos, sin)``.
        ``mask (..., n_mates)``: which teammate slots hold a teammate (None: all of them);
        the teammates' mean runs over those only.
        """
        lead = obs.shape[:-1]
        x = obs.reshape(-1, self.layout.obs_dim) if obs.dim() != 2 else obs
        if mask is not None:
            mask = mask.reshape(-1, self.layout.n_mates).to(x.dtype)
        cos, sin = self.goal_frame(x, mask)
        if self.frame == "goal":
            x = self.to_goal_frame(x, cos, sin)
        relu = torch.relu
        # Lidar: (B, n_beams, 1) channels-last -> two circular strided convolutions -> FC.
        scan = (x[:, self.layout.lidar] * self.lidar_scale).unsqueeze(-1)
        scan = relu(circular_conv1d(scan, self.conv1, self.windows1))
        scan = relu(circular_conv1d(scan, self.conv2, self.windows2))
        scan = relu(self.lidar_fc(scan.flatten(1)))  # (B, L2 * 32), position-major
        # Teammates: one shared FC+ReLU per relative position, averaged (order-insensitive).
        if self.layout.n_mates > 0:
            mates = x[:, self.layout.mates].reshape(-1, self.layout.n_mates, 2)
            mates = relu(self.mate_fc(mates * self.mate_scale))
            if mask is None:
                mates = mates.mean(dim=1)
            else:
                m = mask.unsqueeze(-1)
                mates = (mates * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)
        else:
            mates = x.new_zeros(x.shape[0], MATE_FC)
        goal = x[:, self.layout.goal]
        team_goal = self.team_goal(x, mask)
        goal_feat = torch.cat([self._goal_features(goal), self._goal_features(team_goal)],
                              dim=-1)
        vel = x[:, self.layout.vel] * self.vel_scale
        out = relu(self.fc(torch.cat([scan, mates, goal_feat, vel], dim=-1)))
        if obs.dim() != 2:
            return (out.reshape(*lead, FEATURES), cos.reshape(*lead, 1), sin.reshape(*lead, 1))
        return out, cos, sin


class RobotPolicy(nn.Module):
    """Robot-level policy pi_hat_theta: Gaussian over the body-frame velocity command [m/s]."""

    def __init__(self, spec: TeamSpec, init_std: float = 0.2, frame: str = "goal") -> None:
        """Build the network.

        ``init_std``: the initial sigma as a fraction of ``v_max`` (same for both axes);
        ``frame``: the encoder's input frame (:data:`FRAMES`).
        """
        super().__init__()
        if not init_std > 0:
            raise ValueError(f"init_std must be > 0, got {init_std!r}")
        self.encoder = RobotEncoder(spec, frame=frame)
        self.mean_head = layer_init(nn.Linear(FEATURES, 2), std=0.01)
        self.register_buffer("v_max", torch.tensor(float(spec.v_max)))
        self.register_buffer("swap", torch.tensor([1, 0]), persistent=False)
        self.register_buffer("perp", torch.tensor([-1.0, 1.0]), persistent=False)
        self.log_std = nn.Parameter(torch.full((2,), math.log(init_std * spec.v_max)))

    recurrent = False
    """Whether the policy carries a hidden state (see :class:`RecurrentRobotPolicy`)."""
    hidden_size = 0

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Deterministic action = Gaussian mean ``(..., 2)`` [m/s, body frame] (unclipped).

        In the goal frame the head's output is turned back into the body frame by ``R(phi)``.
        ``mask``: which teammate slots hold a teammate (:meth:`RobotEncoder.encode`).
        """
        features, cos, sin = self.encoder.encode(obs, mask)
        return self.turn_back(self.v_max * self.mean_head(features), cos, sin)

    def turn_back(self, out: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor
                  ) -> torch.Tensor:
        """The head's goal-frame output ``(..., 2)`` in the body frame, ``R(phi) out``."""
        if self.encoder.frame == "body":
            return out
        # R(phi) a = cos a + sin (-a_y, a_x); the form keeps the ONNX output shape (batch, 2).
        return cos * out + sin * out.index_select(-1, self.swap) * self.perp


HIDDEN = 128
"""Size of the recurrent policy's hidden state h."""


class RecurrentRobotPolicy(RobotPolicy):
    """The robot-level policy with memory: pi(a_t | o_t, h_{t-1}), h_t = GRU(features_t, h_{t-1}).

    The paper's encoder (:class:`RobotEncoder`, unchanged, same observation) feeds a GRU cell
    (Cho et al. 2014) of ``hidden`` units; the mean head reads the encoder's features and the
    new state together, so the reactive path stays one linear layer from the output and the
    memory adds to it. The state is the robot's own: each robot carries its ``h``, which starts
    at zero at the beginning of every episode (:meth:`initial_state`) and is the caller's to
    keep between steps, as in sb3-contrib's ``predict(obs, state, episode_start)``.
    """

    recurrent = True

    def __init__(self, spec: TeamSpec, init_std: float = 0.2, frame: str = "goal",
                 hidden: int = HIDDEN) -> None:
        """Build the network; ``hidden`` is the size of h (the rest as :class:`RobotPolicy`)."""
        super().__init__(spec, init_std=init_std, frame=frame)
        if not (isinstance(hidden, int) and hidden >= 1):
            raise ValueError(f"hidden must be an int >= 1, got {hidden!r}")
        self.hidden_size = hidden
        self.gru = nn.GRUCell(FEATURES, hidden)
        self.mean_head = layer_init(nn.Linear(FEATURES + hidden, 2), std=0.01)

    def initial_state(self, batch: int) -> torch.Tensor:
        """The state at the start of an episode: zeros ``(batch, hidden)``."""
        return torch.zeros(batch, self.hidden_size, device=self.v_max.device)

    def step(self, obs: torch.Tensor, h: torch.Tensor, mask: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: ``(mean (B, 2), h' (B, hidden))`` from ``obs (B, obs_dim)`` and ``h``."""
        features, cos, sin = self.encoder.encode(obs, mask)
        h_next = self.gru(features, h)
        out = self.v_max * self.mean_head(torch.cat([features, h_next], dim=-1))
        return self.turn_back(out, cos, sin), h_next

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None,
                h: torch.Tensor | None = None) -> torch.Tensor:
        """The mean of one step from ``h`` (zeros when None): an episode's first step."""
        x = obs.reshape(-1, obs.shape[-1])
        state = self.initial_state(x.shape[0]) if h is None else h.reshape(x.shape[0], -1)
        mean, _ = self.step(x, state, mask)
        return mean.reshape(*obs.shape[:-1], 2)

    def unroll(self, obs: torch.Tensor, h0: torch.Tensor, starts: torch.Tensor,
               mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Means ``(T, B, 2)`` and the last state of sequences ``obs (T, B, obs_dim)``.

        ``h0 (B, hidden)`` is the state before the first step; ``starts (T, B)`` marks the
        steps that begin an episode, where the state is zeroed before the step (CleanRL's
        recurrent PPO). The encoder runs on all ``T * B`` rows at once, the GRU step by step.
        """
        t_len, b = obs.shape[:2]
        features, cos, sin = self.encoder.encode(
            obs.reshape(t_len * b, -1), None if mask is None else mask.reshape(t_len * b, -1))
        features = features.reshape(t_len, b, -1)
        keep = (~starts.bool()).to(features.dtype).unsqueeze(-1)
        h = h0
        states = []
        for t in range(t_len):
            h = self.gru(features[t], h * keep[t])
            states.append(h)
        hs = torch.stack(states)
        out = self.v_max * self.mean_head(torch.cat([features, hs], dim=-1))
        mean = self.turn_back(out.reshape(t_len * b, 2), cos, sin).reshape(t_len, b, 2)
        return mean, h


def make_policy(spec: TeamSpec, init_std: float = 0.2, frame: str = "goal",
                hidden: int = 0) -> RobotPolicy:
    """A :class:`RobotPolicy` (``hidden`` 0) or a :class:`RecurrentRobotPolicy` of ``hidden``."""
    if hidden:
        return RecurrentRobotPolicy(spec, init_std=init_std, frame=frame, hidden=hidden)
    return RobotPolicy(spec, init_std=init_std, frame=frame)


class TeamValue(nn.Module):
    """Value function V_phi: centralized team value (joint, MAPPO) or per-robot value (IPPO)."""

    def __init__(self, spec: TeamSpec, centralized: bool = True, frame: str = "goal") -> None:
        """Encoder shared across robots; ``centralized`` averages features over robots first.

        ``frame``: the encoder's input frame (:data:`FRAMES`).
        """
        super().__init__()
        self.centralized = bool(centralized)
        self.n_robots = spec.n_robots
        self.encoder = RobotEncoder(spec, frame=frame)
        self.fc = layer_init(nn.Linear(FEATURES, HEAD_HIDDEN))
        self.out = layer_init(nn.Linear(HEAD_HIDDEN, 1), std=1.0)

    def forward(self, team_obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Values of team observations ``(..., N, obs_dim)``: ``(...)`` or ``(..., N)`` (IPPO).

        ``mask (..., N, n_mates)``: a smaller team in this layout, its observations padded
        (``core.observation.pad_teammates``); then N may be any team size up to the layout's.
        """
        if team_obs.dim() < 2 or (mask is None and team_obs.shape[-2] != self.n_robots):
            raise ValueError(
                f"team_obs must be (..., {self.n_robots}, obs_dim), got {tuple(team_obs.shape)}"
            )
        if mask is not None and mask.shape[-2] != team_obs.shape[-2]:
            raise ValueError(f"mask {tuple(mask.shape)} does not fit team_obs "
                             f"{tuple(team_obs.shape)}")
        features = self.encoder(team_obs, mask)
        if self.centralized:
            features = features.mean(dim=-2)
        return self.out(torch.relu(self.fc(features))).squeeze(-1)


def gaussian_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, action: torch.Tensor
) -> torch.Tensor:
    """Log density of ``action`` under the diagonal Gaussian, summed over the 2 action axes."""
    z = (action - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - 0.5 * math.log(2.0 * math.pi)).sum(dim=-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of the diagonal Gaussian (one robot's action distribution), a scalar."""
    return (log_std + 0.5 * (1.0 + math.log(2.0 * math.pi))).sum()


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return int(sum(p.numel() for p in module.parameters() if p.requires_grad))


def numpy_obs(obs: np.ndarray) -> torch.Tensor:
    """A float32 torch view of a numpy observation array (no copy when already float32)."""
    return torch.as_tensor(np.ascontiguousarray(obs, dtype=np.float32))
