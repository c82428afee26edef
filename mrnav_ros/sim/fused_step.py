"""The fused world step: one environment's whole step in one compiled call.

Used by ``BatchedWorld(backend="fused")``, for small batches where numpy's per-call overhead
dominates (the ROS sim node steps B = 1). It transcribes ``core.observation.clip_action`` /
``body_to_world`` / ``observe_team``, ``core.reward.team_reward`` and
``core.metrics.episode_status`` operation by operation in the same float32 arithmetic, and
calls the per-robot kernels of :mod:`mrnav_ros.sim.geometry_kernels` for the swept collisions
and the lidar. It is not a second definition to maintain freely: ``test/test_world.py`` checks
every step of it against the core functions and requires bit-identical positions, observations
and statuses between the two backends (rewards agree within 1e-5: numpy's float32 ``arccos`` is
not correctly rounded, numba's is), so any change to a core definition fails the tests until
the transcription follows.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from mrnav_ros.core.reward import SPEED_EPS, RewardTerms
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.geometry_kernels import (
    SERIAL_BELOW,
    env_pair_distance,
    robot_clearance,
    robot_scan,
)
from mrnav_ros.sim.noise import SimNoise
from mrnav_ros.sim.packed_scenes import PackedScenes

__all__ = ["FUSED_PARAMS", "GEOMETRY_KERNELS_SHA256", "N_TERMS", "FusedStepper", "fused_kernel"]

GEOMETRY_KERNELS_SHA256 = "68fdaf7eb86a539f49a59c6fbe7c61cc14e33c9c8ade9b3d40d6b0d4448e6136"
"""SHA-256 of ``sim/geometry_kernels.py``, whose kernels the fused step compiles into its code.

numba's cache (``cache=True``) is keyed by the source of the file that defines a function, but
the cached fused step holds its own compiled copy of the geometry kernels it calls: an edit of
``geometry_kernels.py`` alone would leave it stale. ``test/test_sim_kernels.py`` checks this
digest, so such an edit also changes this file, and numba recompiles the fused step."""

FUSED_PARAMS = ("v_max", "dt", "radius", "lidar_range", "half_width", "spacing", "arena",
                "comm_range", "goal_eps", "r_goal", "r_collision", "r_e", "w_g", "w_c", "w_f",
                "w_p", "speed_eps", "mst")
"""Order of the scalar parameters in the ``params`` array of the fused kernel (``mst``: 1 for
the spanning-tree connectivity rule, 0 for the paper's pairwise one)."""

N_TERMS = 6
"""Rows of the fused step's ``terms (6, B)`` output: total, efficiency, goal, collision,
connectivity, smoothness (the order of ``core.reward.RewardTerms``)."""


@nb.njit(cache=True, fastmath=False)
def _mst_violation(b, pos, comm):  # pragma: no cover - numba
    """``(sum of max(0, |e| - d) over the tree edges, N - 1)`` of ``pos[b]``.

    ``core.metrics.mst_edge_lengths`` transcribed: Prim from robot 0, the first of equal
    candidates by index, float32 lengths.
    """
    f32 = np.float32
    n = pos.shape[1]
    best = np.empty(n, np.float32)
    in_tree = np.zeros(n, np.bool_)
    in_tree[0] = True
    for j in range(n):
        ex = pos[b, 0, 0] - pos[b, j, 0]
        ey = pos[b, 0, 1] - pos[b, j, 1]
        best[j] = math.sqrt(ex * ex + ey * ey)
    viol = f32(0.0)
    for _ in range(n - 1):
        k = -1
        for j in range(n):
            if not in_tree[j] and (k < 0 or best[j] < best[k]):
                k = j
        viol += max(best[k] - comm, f32(0.0))
        in_tree[k] = True
        for j in range(n):
            ex = pos[b, k, 0] - pos[b, j, 0]
            ey = pos[b, k, 1] - pos[b, j, 1]
            best[j] = min(best[j], f32(math.sqrt(ex * ex + ey * ey)))
    return viol, n - 1


@nb.njit(cache=True, fastmath=False)
def _fused_env(b, actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
               scene_of, segments, groups, group_circle, group_poly, n_groups, beams, params,
               do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos, new_vel,
               ranges, obs, terms, status, collided, acc_return, acc_violation, done,
               truncated, clear, pair):  # pragma: no cover - numba
    """One environment's whole step; mirrors the core functions operation by operation.

    The float32 arithmetic follows numpy's: Python-float constants become float32 before
    they meet float32 arrays (NEP 50), so they are cast here explicitly.
    """
    f32 = np.float32
    n = positions.shape[1]
    v_max = params[0]
    dt = f32(params[1])
    radius = params[2]
    lidar_range = params[3]
    # 1. core.observation.clip_action (float64 inside, float32 out), then body_to_world.
    for i in range(n):
        ax = np.float64(actions[b, i, 0])
        ay = np.float64(actions[b, i, 1])
        if not (math.isfinite(ax) and math.isfinite(ay)):
            ax = 0.0
            ay = 0.0
        big = max(max(abs(ax), abs(ay)), 1e-300)
        norm = math.hypot(ax / big, ay / big) * big
        scale = v_max / max(norm, 1e-300) if norm > v_max else 1.0
        cx = f32(ax * scale)
        cy = f32(ay * scale)
        c = cos_h[b, i]
        s = sin_h[b, i]
        vx = c * cx - s * cy
        vy = s * cx + c * cy
        new_vel[b, i, 0] = vx
        new_vel[b, i, 1] = vy
        if move_noise.shape[0]:
            vx = vx + move_noise[b, i, 0]
            vy = vy + move_noise[b, i, 1]
        new_pos[b, i, 0] = positions[b, i, 0] + dt * vx
        new_pos[b, i, 1] = positions[b, i, 1] + dt * vy
    # 2. Swept collisions (the same kernels as the batched path).
    hit = False
    for i in range(n):
        robot_clearance(b, i, positions, new_pos, scene_of, segments, groups, group_circle,
                     group_poly, n_groups, radius, params[6], clear)
        if clear[b, i] < radius:
            hit = True
    if n > 1:
        env_pair_distance(b, positions, new_pos, pair)
        if pair[b] < 2.0 * radius:
            hit = True
    collided[b] = hit
    # 3. core.reward.team_reward (float32).
    inv_n = f32(n)
    sx0 = f32(0.0)
    sy0 = f32(0.0)
    sx1 = f32(0.0)
    sy1 = f32(0.0)
    for i in range(n):
        sx0 += positions[b, i, 0]
        sy0 += positions[b, i, 1]
        sx1 += new_pos[b, i, 0]
        sy1 += new_pos[b, i, 1]
    dx = sx0 / inv_n - goal[b, 0]
    dy = sy0 / inv_n - goal[b, 1]
    dist_prev = math.sqrt(dx * dx + dy * dy)
    dx = sx1 / inv_n - goal[b, 0]
    dy = sy1 / inv_n - goal[b, 1]
    dist_next = math.sqrt(dx * dx + dy * dy)
    at_goal = dist_next <= f32(params[8])
    r_g = f32(params[9]) if at_goal else dist_prev - dist_next
    r_c = f32(params[10]) if hit else f32(0.0)
    viol = f32(0.0)
    n_pairs = 0
    comm = f32(params[7])
    if params[17] == 0.0:
        for i in range(n):
            for j in range(i + 1, n):
                ex = new_pos[b, i, 0] - new_pos[b, j, 0]
                ey = new_pos[b, i, 1] - new_pos[b, j, 1]
                viol += max(math.sqrt(ex * ex + ey * ey) - comm, f32(0.0))
                n_pairs += 1
    else:
        viol, n_pairs = _mst_violation(b, new_pos, comm)
    if n_pairs:
        viol = viol / f32(n_pairs)
    acc_violation[b] += viol  # float64 += float32, as the world's numpy accumulation
    r_f = f32(0.0) - viol
    eps = f32(params[16])
    turn = f32(0.0)
    for i in range(n):
        ux = velocities[b, i, 0]
        uy = velocities[b, i, 1]
        wx = new_vel[b, i, 0]
        wy = new_vel[b, i, 1]
        s0 = math.sqrt(ux * ux + uy * uy)
        s1 = math.sqrt(wx * wx + wy * wy)
        m0 = s0 >= eps
        m1 = s1 >= eps
        if m0 != m1:
            angle = f32(math.pi / 2)
        elif m0:
            cosv = min(max((ux * wx + uy * wy) / (s0 * s1), f32(-1.0)), f32(1.0))
            angle = math.acos(cosv)
        else:
            angle = f32(0.0)
        turn += angle
    r_p = -(turn / f32(n))
    eff = f32(params[11])
    goal_term = f32(params[12]) * r_g
    coll_term = f32(params[13]) * r_c
    conn_term = f32(params[14]) * r_f
    smooth_term = f32(params[15]) * r_p
    total = eff + goal_term + coll_term + conn_term + smooth_term
    terms[0, b] = total
    acc_return[b] += total
    terms[1, b] = eff
    terms[2, b] = goal_term
    terms[3, b] = coll_term
    terms[4, b] = conn_term
    terms[5, b] = smooth_term
    # 4. core.metrics.episode_status: collision > success > timeout > running.
    t[b] += 1
    if hit:
        status[b] = 2
    elif at_goal:
        status[b] = 1
    elif t[b] >= horizon:
        status[b] = 3
    else:
        status[b] = 0
    done[b] = status[b] != 0
    truncated[b] = status[b] == 3
    # 5. Lidar, sensor noise, core.observation.observe_team.
    row = ranges[b]
    if do_lidar:
        for i in range(n):
            robot_scan(b, i, new_pos, headings, scene_of, segments, groups, group_circle,
                        group_poly, n_groups, beams, params[5], params[4], lidar_range, radius,
                        True, ranges)
    else:
        for i in range(n):
            for k in range(row.shape[1]):
                row[i, k] = lidar_range
    lr32 = f32(lidar_range)
    if range_noise.shape[0]:
        for i in range(n):
            for k in range(row.shape[1]):
                row[i, k] = min(max(row[i, k] + range_noise[b, i, k], f32(0.0)), lr32)
    if dropped.shape[0]:
        for i in range(n):
            for k in range(row.shape[1]):
                if dropped[b, i, k]:
                    row[i, k] = lr32
    n_beams = row.shape[1]
    for i in range(n):
        px = new_pos[b, i, 0]
        py = new_pos[b, i, 1]
        if mocap_noise.shape[0]:
            px = px + mocap_noise[b, i, 0]
            py = py + mocap_noise[b, i, 1]
        c = cos_h[b, i]
        s = sin_h[b, i]
        o = obs[b, i]
        vx = new_vel[b, i, 0]
        vy = new_vel[b, i, 1]
        o[0] = c * vx + s * vy
        o[1] = c * vy - s * vx
        gx = goal[b, 0] - px
        gy = goal[b, 1] - py
        o[2] = c * gx + s * gy
        o[3] = c * gy - s * gx
        col = 4
        for j in range(n):
            if j == i:
                continue
            qx = new_pos[b, j, 0]
            qy = new_pos[b, j, 1]
            if mocap_noise.shape[0]:
                qx = qx + mocap_noise[b, j, 0]
                qy = qy + mocap_noise[b, j, 1]
            rx = qx - px
            ry = qy - py
            o[col] = c * rx + s * ry
            o[col + 1] = c * ry - s * rx
            col += 2
        for k in range(n_beams):
            o[col + k] = row[i, k]


@nb.njit(cache=True, parallel=True, fastmath=False)
def _fused_parallel(actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                    scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                    params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                    new_vel, ranges, obs, terms, status, collided, acc_return, acc_violation,
                    done, truncated, clear, pair):  # pragma: no cover - numba
    """The fused step of every environment, ``prange`` over B; returns how many finished."""
    for b in nb.prange(positions.shape[0]):
        _fused_env(b, actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                   scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                   params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                   new_vel, ranges, obs, terms, status, collided, acc_return,
                   acc_violation, done, truncated, clear, pair)
    n_done = 0
    for b in range(positions.shape[0]):
        n_done += done[b]
    return n_done


@nb.njit(cache=True, fastmath=False)
def _fused_serial(actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                  scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                  params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                  new_vel, ranges, obs, terms, status, collided, acc_return, acc_violation,
                  done, truncated, clear, pair):  # pragma: no cover - numba
    """The fused step of every environment, one thread; returns how many finished."""
    for b in range(positions.shape[0]):
        _fused_env(b, actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                   scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                   params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                   new_vel, ranges, obs, terms, status, collided, acc_return,
                   acc_violation, done, truncated, clear, pair)
    n_done = 0
    for b in range(positions.shape[0]):
        n_done += done[b]
    return n_done


def fused_kernel(n_robots_total: int):
    """The serial or the parallel fused-step kernel for a batch of ``B*N`` robots."""
    return _fused_serial if n_robots_total < SERIAL_BELOW else _fused_parallel


class FusedStepper:
    """``BatchedWorld(backend="fused")``: the fused kernel, its parameters and scratch arrays."""

    def __init__(self, spec: TeamSpec, n_envs: int, arena: float) -> None:
        """Pack the scalar parameters of ``spec`` (``arena``: walled side, 0 for none)."""
        values = {"v_max": spec.v_max, "dt": spec.dt, "radius": spec.radius,
                  "lidar_range": spec.lidar_range, "half_width": spec.beam_half_width,
                  "spacing": spec.beam_spacing, "arena": arena,
                  "comm_range": spec.comm_range, "goal_eps": spec.goal_eps,
                  "r_goal": spec.r_goal, "r_collision": spec.r_collision, "r_e": spec.r_e,
                  "w_g": spec.w_g, "w_c": spec.w_c, "w_f": spec.w_f, "w_p": spec.w_p,
                  "speed_eps": SPEED_EPS, "mst": float(spec.connectivity == "mst")}
        self.spec = spec
        self.n_envs = int(n_envs)
        self.params = np.array([values[k] for k in FUSED_PARAMS], np.float64)
        b, n = self.n_envs, spec.n_robots
        self.kernel = fused_kernel(b * n)
        self.clear = np.empty((b, n), np.float64)
        self.pair = np.empty(b, np.float64)
        self.ranges = np.empty((b, n, spec.n_beams), np.float32)
        self.none3 = np.zeros((0, 0, 0), np.float32)
        self.none_mask = np.zeros((0, 0, 0), np.bool_)

    def step(self, a: np.ndarray, positions: np.ndarray, headings: np.ndarray,
             cos_h: np.ndarray, sin_h: np.ndarray, velocities: np.ndarray, goal: np.ndarray,
             t: np.ndarray, horizon: int, scene_of: np.ndarray, table: PackedScenes,
             beams: np.ndarray, lidar: bool, noise: SimNoise, rng: np.random.Generator,
             acc_return: np.ndarray, acc_violation: np.ndarray,
             move_offset: np.ndarray | None = None) -> tuple[Any, ...]:
        """Steps 1-6 of every environment (actions already checked; the world's state arrays).

        ``move_offset (B, N, 2)``: a velocity added to the command for the motion only (the
        command delay's, drawn by the world before this call), or None.

        ``t``, ``acc_return`` and ``acc_violation`` are updated in place. Returns ``(new
        positions, new velocities, fresh obs, terms, status, collided, done, truncated, any
        done)``.
        """
        spec = self.spec
        nz = noise
        b, n, nb = self.n_envs, spec.n_robots, spec.n_beams
        # Noise is drawn in the same order as the core path (same stream, same trajectories).
        move = self.none3 if move_offset is None else move_offset
        if nz.action_noise_std > 0:
            drawn = rng.normal(0.0, nz.action_noise_std, (b, n, 2)).astype(np.float32)
            move = drawn if move_offset is None else move_offset + drawn
        range_noise = self.none3
        if nz.lidar_noise_std > 0:
            range_noise = rng.normal(0.0, nz.lidar_noise_std, (b, n, nb)).astype(np.float32)
        dropped = self.none_mask
        if nz.beam_dropout > 0:
            dropped = rng.random((b, n, nb)) < nz.beam_dropout
        mocap = self.none3
        if nz.mocap_noise_std > 0:
            mocap = rng.normal(0.0, nz.mocap_noise_std, (b, n, 2)).astype(np.float32)
        new_pos = np.empty((b, n, 2), np.float32)
        new_vel = np.empty((b, n, 2), np.float32)
        obs = np.empty((b, n, spec.obs_dim), np.float32)
        terms = np.empty((N_TERMS, b), np.float32)
        status = np.empty(b, np.int8)
        flags = np.empty((3, b), np.bool_)  # collided, done, truncated
        n_done = self.kernel(
            a, positions, headings, cos_h, sin_h, velocities, goal, t, horizon, scene_of,
            table.segments, table.groups, table.group_circle, table.group_poly, table.n_groups,
            beams, self.params, lidar, move, range_noise, dropped, mocap, new_pos, new_vel,
            self.ranges, obs, terms, status, flags[0], acc_return, acc_violation, flags[1],
            flags[2], self.clear, self.pair)
        return (new_pos, new_vel, obs, dict(zip(RewardTerms._fields, terms)), status, flags[0],
                flags[1], flags[2], n_done > 0)
