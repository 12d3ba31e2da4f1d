r"""Compiled loops of the quasi-static fast path (numba, ``cache=True``).

A filter call on one robot runs a few dozen numpy operations on arrays of a few hundred cells,
so its cost is the per-call overhead of numpy, not the arithmetic. These kernels fuse those
operations into one pass each. The formulas are those of :mod:`cbfqp.world_model`,
:mod:`cbfqp.qp`, :mod:`cbfqp.reward` and :mod:`cbfqp.solvers.solution`, whose functions call these
kernels and document them (units, signs, the derivation of the Jacobian);
``tests/test_cbf_kernels.py`` compares each kernel with the numpy expression it replaced.

Compiled on first use and cached on disk next to this file (numba's ``cache=True``), so a fresh
checkout pays the compilation once per input dtype.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: ``floor_mode`` codes of :func:`prepare_cells` (``FilterConfig.condition.distance_floor``).
FLOOR_MODES = {"off": 0, "all": 1, "moving": 2}
#: The ``nonfinite`` codes of :func:`box_inputs`: the input with a NaN or an infinity.
NONFINITE_INPUTS = {1: "obs['costmap']", 2: "obs['velocity']", 3: "action"}


def compilable(array: np.ndarray) -> np.ndarray:
    """``array`` (numeric) as the kernels take it, the same values: bool viewed as uint8,
    float16 as float32, a non-native byte order swapped to the native one (numba has none of
    these three)."""
    if array.dtype == np.bool_:
        return array.view(np.uint8)
    if array.dtype == np.float16:
        return array.astype(np.float32)
    if not array.dtype.isnative:
        return array.astype(array.dtype.newbyteorder("="))
    return array


@njit(cache=True)
def _required(h: float, alpha: float, no_worse: bool) -> float:
    """:func:`cbfqp.barrier.required_next` of one cell (m)."""
    if no_worse:
        return h - alpha * max(h, 0.0)
    return (1.0 - alpha) * h


@njit(cache=True)
def box_inputs(
    raw: np.ndarray,
    measured: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    maps: np.ndarray,
    inner: np.ndarray,
    threshold: float,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The inputs of a filter call on a batch of ``N``, as :meth:`cbfqp.SafetyFilter.filter`
    documents them: the nominal actions ``raw [N, 2]`` and the measured velocities ``measured
    [N, 2]`` clipped into the box ``[low, high]`` (``[2]`` each; m/s, rad/s), whether each
    changed (bool ``[N]`` each), and ``contact`` (bool ``[N]``): a flat cell ``inner [I]`` of the
    last frame of ``maps [N, K, HW]`` occupied (above ``threshold``).

    Returns ``(nonfinite, nominal, projected, velocity, velocity_clipped, contact)``:
    ``nonfinite`` is the first input with a NaN or an infinity (``NONFINITE_INPUTS``: 0 none,
    1 ``maps``, 2 ``measured``, 3 ``raw``; the other outputs are then meaningless)."""
    n = raw.shape[0]
    nominal = np.empty((n, 2))
    velocity = np.empty((n, 2))
    projected = np.zeros(n, np.bool_)
    clipped = np.zeros(n, np.bool_)
    contact = np.zeros(n, np.bool_)
    last = maps.shape[1] - 1
    for k in range(n):
        for f in range(last + 1):
            if not all_finite(maps[k, f]):
                return 1, nominal, projected, velocity, clipped, contact
    for values, code in ((measured, 2), (raw, 3)):
        for k in range(n):
            if not (np.isfinite(values[k, 0]) and np.isfinite(values[k, 1])):
                return code, nominal, projected, velocity, clipped, contact
    for k in range(n):
        for j in range(2):
            a = min(max(raw[k, j], low[j]), high[j])
            nominal[k, j] = a
            projected[k] |= a != raw[k, j]
            u = min(max(measured[k, j], low[j]), high[j])
            velocity[k, j] = u
            clipped[k] |= u != measured[k, j]
        for i in range(inner.shape[0]):
            if maps[k, last, inner[i]] > threshold:
                contact[k] = True
                break
    return 0, nominal, projected, velocity, clipped, contact


@njit(cache=True)
def objective_vectors(nominal: np.ndarray, cv: float, cw: float, rho: float) -> np.ndarray:
    """``q = (cv v_nom, cw w_nom, rho)`` ``[N, 3]`` of ``nominal [N, 2]``
    (:func:`cbfqp.qp.objective_vector`, ``cv = -2 w_v^2``, ``cw = -2 w_w^2``)."""
    n = nominal.shape[0]
    q = np.empty((n, 3))
    for k in range(n):
        q[k, 0] = cv * nominal[k, 0]
        q[k, 1] = cw * nominal[k, 1]
        q[k, 2] = rho
    return q


@njit(cache=True)
def weighted_objective(
    safe: np.ndarray,
    nominal: np.ndarray,
    weights: np.ndarray,
    slack: np.ndarray,
    slack_weight: float,
    slack_quadratic: float,
) -> np.ndarray:
    """``||W (a - a_nom)||^2 + rho eps + mu eps^2`` ``[N]`` of the actions ``safe [N, 2]``
    against ``nominal [N, 2]`` (m/s, rad/s), ``W = diag(weights)`` and slacks ``slack [N]`` (m)
    (:class:`cbfqp.FilterResult`'s ``objective``)."""
    n = safe.shape[0]
    out = np.empty(n)
    for k in range(n):
        dv = (safe[k, 0] - nominal[k, 0]) * weights[0]
        dw = (safe[k, 1] - nominal[k, 1]) * weights[1]
        out[k] = (dv * dv + dw * dw) + (slack_weight + slack_quadratic * slack[k]) * slack[k]
    return out


@njit(cache=True)
def prepare_cells(
    maps: np.ndarray,
    threshold: float,
    table: np.ndarray,
    floor_candidate: np.ndarray,
    velocity: np.ndarray,
    t_h: float,
    r_min: float,
    r_max: float,
    alpha: float,
    no_worse: bool,
    floor_mode: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The occupied cells of the last frame and the rows of their conditions, for a batch.

    ``maps [N, K, HW]`` (any numeric dtype; occupied above ``threshold``; frames oldest first),
    ``table [HW, 5]`` the per-cell ``x, y, r`` (m), velocity factor and lower bound of
    :meth:`cbfqp.world_model.QuasiStaticModel._cell_table`, ``floor_candidate [HW]`` bool,
    ``velocity [N, 2]`` the measured velocities (``v0 = velocity[:, 0]``, m/s). A candidate
    cell gets a distance-floor row when ``floor_mode`` is ``"all"``, or ``"moving"`` and it is
    either not occupied in every earlier frame or inside ``r_min`` (the contact rule of
    :func:`cbfqp.world_model.floor_cells`).

    Returns (few arrays: numba boxes each returned array, which costs more than a cheap loop):

    * ``occupied [3, P]`` int64: robot, cell and flat index ``robot * HW + cell`` of the ``P``
      occupied cells, in robot then cell order;
    * ``occupied_xyh [3, P]``: their ``x``, ``y`` (m) and ``h = min(r - v0 t_h factor - r_min,
      r_max)`` (m);
    * ``row_index [3, C + F]`` int64: robot, cell and position among the occupied cells of the
      rows: per robot, its considered cells, then its cells with a distance-floor row (``C``
      and ``F`` in all);
    * ``rows [4, C + F]``: ``x``, ``y``, ``h`` (the floor rows' ``h0 = min(r - r_min, r_max)``)
      and the ``t_h`` factor (1 barrier row, 0 floor row) of the rows in that order, the order
      of :attr:`cbfqp.world_model.QuasiStaticPrepared.rows`;
    * ``selected [C]`` int64: the positions among the occupied cells of the considered ones.
    """
    n, frames, hw = maps.shape
    last = frames - 1
    # the cells c of the occupied cells, robot by robot (robot k's from starts[k]), without a
    # branch per cell: most cells are free, and a mispredicted branch costs more than the store
    cells = np.empty(n * hw, np.int32)
    starts = np.empty(n + 1, np.int64)
    count = 0
    for k in range(n):
        starts[k] = count
        for c in range(hw):
            cells[count] = c
            count += maps[k, last, c] > threshold
    starts[n] = count
    occupied = np.empty((3, count), np.int64)
    occupied_xyh = np.empty((3, count))
    positions = np.empty(2 * count, np.int64)
    floor_h = np.empty(count)
    n_sel = 0
    n_floor = 0
    for k in range(n):
        vt = velocity[k, 0] * t_h
        for p in range(starts[k], starts[k + 1]):
            c = np.int64(cells[p])
            r = table[c, 2]
            h = min(r - vt * table[c, 3] - r_min, r_max)
            occupied[0, p] = k
            occupied[1, p] = c
            occupied[2, p] = k * hw + c
            occupied_xyh[0, p] = table[c, 0]
            occupied_xyh[1, p] = table[c, 1]
            occupied_xyh[2, p] = h
            if table[c, 4] < _required(h, alpha, no_worse):
                positions[n_sel] = p
                n_sel += 1
            if floor_mode != 0 and floor_candidate[c]:
                # every cell inside r_min gets its row (the contact rule), moving or not
                moving = floor_mode == 1 or r < r_min
                for f in range(last):  # "moving": not occupied in every earlier frame
                    if not maps[k, f, c] > threshold:
                        moving = True
                        break
                if moving:
                    positions[count + n_floor] = p
                    floor_h[n_floor] = min(r - r_min, r_max)
                    n_floor += 1
    m = n_sel + n_floor
    row_index = np.empty((3, m), np.int64)
    rows = np.empty((4, m))
    i_sel = 0  # both lists are in robot order: merge them, a robot's barrier rows first
    i_floor = 0
    for i in range(m):
        take_floor = i_sel == n_sel or (
            i_floor < n_floor
            and occupied[0, positions[count + i_floor]] < occupied[0, positions[i_sel]]
        )
        if take_floor:
            q = positions[count + i_floor]
            rows[2, i] = floor_h[i_floor]
            rows[3, i] = 0.0
            i_floor += 1
        else:
            q = positions[i_sel]
            rows[2, i] = occupied_xyh[2, q]
            rows[3, i] = 1.0
            i_sel += 1
        row_index[0, i] = occupied[0, q]
        row_index[1, i] = occupied[1, q]
        row_index[2, i] = q
        rows[0, i] = occupied_xyh[0, q]
        rows[1, i] = occupied_xyh[1, q]
    return occupied, occupied_xyh, row_index, rows, positions[:n_sel].copy()


@njit(cache=True)
def arc(v: float, w: float, dt: float, taylor_phi: float) -> tuple[float, ...]:
    """:func:`cbfqp.world_model.unicycle_arc` of one robot (``v`` m/s, ``w`` rad/s, ``dt`` s;
    its Taylor series below ``|w dt| < taylor_phi``): ``(px, py, phi, dpx_dv, dpy_dv, dpx_dw,
    dpy_dw)``, the same formula in scalars."""
    phi = w * dt
    q = phi * phi
    if abs(phi) < taylor_phi:
        a = 1.0 - q / 6.0 * (1.0 - q / 20.0)
        b = 0.5 * phi * (1.0 - q / 12.0 * (1.0 - q / 30.0))
        da = -phi / 3.0 * (1.0 - q / 10.0 * (1.0 - q / 28.0))
        db = 0.5 * (1.0 - q / 4.0 * (1.0 - q / 18.0))
    else:
        s, c = np.sin(phi), np.cos(phi)
        a = s / phi
        b = (1.0 - c) / phi
        da = (c - a) / phi
        db = a - b / phi
    vdt = v * dt
    return vdt * a, vdt * b, phi, dt * a, dt * b, vdt * dt * da, vdt * dt * db


@njit(cache=True)
def robot_constants(action: np.ndarray, dt: float, t_h: float, taylor_phi: float) -> np.ndarray:
    """Per-robot ``[N, 9]`` of the actions ``[N, 2]`` (m/s, rad/s): cos, sin of ``phi``,
    ``R(-phi) p``, ``v t_h``, ``d d'/dv`` (= ``-R(-phi) dp/dv``, the same for every cell) and
    ``R(-phi) dp/dw``, from the arc of :func:`cbfqp.world_model.unicycle_arc` (:func:`arc`)."""
    n = action.shape[0]
    out = np.empty((n, 9))
    for k in range(n):
        v = action[k, 0]
        px, py, phi, px_v, py_v, px_w, py_w = arc(v, action[k, 1], dt, taylor_phi)
        cs, sn = np.cos(phi), np.sin(phi)
        out[k, 0] = cs
        out[k, 1] = sn
        out[k, 2] = cs * px + sn * py
        out[k, 3] = cs * py - sn * px
        out[k, 4] = v * t_h
        out[k, 5] = -(cs * px_v + sn * py_v)
        out[k, 6] = sn * px_v - cs * py_v
        out[k, 7] = cs * px_w + sn * py_w
        out[k, 8] = cs * py_w - sn * px_w
    return out


@njit(cache=True)
def points_next(
    robot: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    weight: np.ndarray,
    action: np.ndarray,
    dt: float,
    t_h: float,
    r_min: float,
    cap: float,
    rho_floor: float,
    closing_only: bool,
    jacobian: bool,
    taylor_phi: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``min(f, cap)`` ``[P]`` (m) and the Jacobian of the uncapped ``f`` ``[P, 2]`` (zeros
    ``[0, 2]`` unless ``jacobian``) of the points ``(x, y)`` (m, robot frame) of robots
    ``robot [P]`` under ``action [N, 2]`` (m/s, rad/s; the arc's Taylor series below
    ``|w dt| = taylor_phi``); ``weight [P]`` multiplies ``t_h`` (0: a distance-floor row). The
    formulas of :func:`cbfqp.world_model._points_next`."""
    consts = robot_constants(action, dt, t_h, taylor_phi)
    p = robot.shape[0]
    f = np.empty(p)
    jac = np.empty((p if jacobian else 0, 2))
    for i in range(p):
        k = robot[i]
        c, s, qx, qy = consts[k, 0], consts[k, 1], consts[k, 2], consts[k, 3]
        dx = c * x[i] + s * y[i] - qx
        dy = c * y[i] - s * x[i] - qy
        dist = np.hypot(dx, dy)
        rho = max(dist, rho_floor)
        inv = 1.0 / rho
        ux = dx * inv
        uy = dy * inv
        vth = consts[k, 4] * weight[i]
        if closing_only and not ux > 0.0:
            vth = 0.0
        f[i] = min(rho - vth * ux - r_min, cap)
        if jacobian:
            gxv, gyv, rwx, rwy = consts[k, 5], consts[k, 6], consts[k, 7], consts[k, 8]
            kk = vth * uy * inv
            ahead = max(ux, 0.0) if closing_only else ux
            t_eff = t_h * weight[i]
            dot_v = ux * gxv + uy * gyv
            cross_v = uy * gxv - ux * gyv
            dot_w = -(ux * rwx + uy * rwy)
            cross_w = ux * rwy - uy * rwx
            jac[i, 0] = (dot_v - t_eff * ahead) - kk * cross_v
            jac[i, 1] = dot_w - kk * (dt * (dist * dist * inv) + cross_w)
    return f, jac


@njit(cache=True)
def qp_data_error(
    P: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> int:
    """What is wrong with QP data of consistent shapes: 0 nothing, 1 a non-finite ``P`` or
    ``q``, 2 a non-finite ``G`` or ``h``, 3 a bound pair with ``lb > ub`` or NaN
    (:func:`cbfqp.solvers.solution.problem_arrays`)."""
    for i in range(P.shape[0]):
        if not np.isfinite(q[i]):
            return 1
        for j in range(P.shape[1]):
            if not np.isfinite(P[i, j]):
                return 1
    for i in range(G.shape[0]):
        if not np.isfinite(h[i]):
            return 2
        for j in range(G.shape[1]):
            if not np.isfinite(G[i, j]):
                return 2
    for i in range(lb.shape[0]):
        if not lb[i] <= ub[i]:
            return 3
    return 0


@njit(cache=True)
def qp_residuals(
    P: np.ndarray,
    q: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    x: np.ndarray,
    z: np.ndarray,
    zb: np.ndarray,
) -> tuple[float, float, float]:
    """``(objective, primal residual, dual residual)`` of ``x`` for ``min 1/2 x'Px + q'x`` s.t.
    ``G x <= h``, ``lb <= x <= ub``: ``1/2 x'Px + q'x``, ``max(0, lb - x, x - ub, G x - h)`` and
    ``max |P x + q + G' z + zb|`` (NaN when ``z`` or ``zb`` is empty: duals unknown)
    (:func:`cbfqp.solvers.solution.make_solution`)."""
    n = x.shape[0]
    m = G.shape[0]
    px = np.zeros(n)  # P x by hand: numba's ``@`` calls BLAS, which costs more than n * n terms
    for i in range(n):
        for j in range(n):
            px[i] += P[i, j] * x[j]
    objective = 0.0
    violation = 0.0
    for i in range(n):
        objective += (0.5 * px[i] + q[i]) * x[i]
        violation = max(violation, lb[i] - x[i], x[i] - ub[i])
    for r in range(m):
        gx = 0.0
        for j in range(n):
            gx += G[r, j] * x[j]
        violation = max(violation, gx - h[r])
    if z.shape[0] != m or zb.shape[0] != n:
        return objective, violation, np.nan
    dual = 0.0
    for j in range(n):
        s = px[j] + q[j] + zb[j]
        for r in range(m):
            s += G[r, j] * z[r]
        dual = max(dual, abs(s))
    return objective, violation, dual


@njit(cache=True, fastmath={"reassoc"})
def all_finite(values: np.ndarray) -> bool:
    """Whether every entry of a 1-D float array is finite: ``x - x`` is 0 for a finite ``x`` and
    NaN for a NaN or an infinity, and a sum with a NaN term is NaN. Only reassociation is
    allowed (so the sum vectorises); NaN and infinity keep their IEEE meaning."""
    if values.shape[0] == 0:
        return True
    acc = values[0] - values[0]  # in the array's own float type (float32 sums vectorise wider)
    for i in range(1, values.shape[0]):
        acc += values[i] - values[i]
    return acc == 0.0


@njit(cache=True)
def any_at(flags: np.ndarray, index: np.ndarray) -> bool:
    """``flags[index].any()`` of a 1-D bool array at int positions ``index``, without the
    gathered copy and numpy's per-call overhead."""
    for i in index:  # noqa: SIM110 (a loop numba compiles, not a generator)
        if flags[i]:
            return True
    return False


@njit(cache=True)
def cell_margins(
    robot: np.ndarray, h: np.ndarray, h_next: np.ndarray, n: int, alpha: float, no_worse: bool
) -> tuple[np.ndarray, np.ndarray]:
    """``margin = h_next - required_next(h)`` ``[C]`` (m) of cells of robots ``robot [C]``
    (sorted), and its minimum per robot ``[n]`` (``inf`` for a robot without cells)."""
    margin = np.empty(robot.shape[0])
    worst = np.full(n, np.inf)
    for i in range(robot.shape[0]):
        m = h_next[i] - _required(h[i], alpha, no_worse)
        margin[i] = m
        if m < worst[robot[i]]:
            worst[robot[i]] = m
    return margin, worst


@njit(cache=True)
def worst_and_reward(
    robot: np.ndarray,
    h: np.ndarray,
    h_next: np.ndarray,
    n: int,
    alpha: float,
    no_worse: bool,
    nominal: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    gamma: float,
    lam: float,
    sigma: float,
    cap: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's worst margin ``[n]`` of :func:`cell_margins` and :func:`cbf_reward` ``[n]``
    of those margins, in one call (:func:`cbfqp.reward.cbf_reward_and_worst`)."""
    margin, worst = cell_margins(robot, h, h_next, n, alpha, no_worse)
    return worst, cbf_reward(margin, robot, nominal, low, high, gamma, lam, sigma, cap)


@njit(cache=True)
def flag_nonfinite(
    robot: np.ndarray, h: np.ndarray, h_next: np.ndarray, jacobian: np.ndarray, flags: np.ndarray
) -> bool:
    """Set ``flags[robot[i]]`` for every cell ``i`` with a non-finite ``h``, ``h_next`` or (when
    ``jacobian`` has a row per cell) Jacobian entry; True when any was set."""
    found = False
    rows = jacobian.shape[0] == robot.shape[0]
    for i in range(robot.shape[0]):
        bad = not (np.isfinite(h[i]) and np.isfinite(h_next[i]))
        if rows and not bad:
            bad = not (np.isfinite(jacobian[i, 0]) and np.isfinite(jacobian[i, 1]))
        if bad:
            flags[robot[i]] = True
            found = True
    return found


@njit(cache=True)
def cbf_reward(
    margin: np.ndarray,
    robot: np.ndarray,
    nominal: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    gamma: float,
    lam: float,
    sigma: float,
    cap: float,
) -> np.ndarray:
    """``r_c`` ``[N]`` of :func:`cbfqp.reward.cbf_reward_cells` (formula in
    :mod:`cbfqp.reward`)."""
    n = nominal.shape[0]
    sum_c = np.zeros(n)
    sum_c2 = np.zeros(n)
    for i in range(margin.shape[0]):
        c = min(max(margin[i], -cap), 0.0)
        sum_c[robot[i]] += c
        sum_c2[robot[i]] += c * c
    out = np.empty(n)
    for k in range(n):
        up = min(gamma * np.hypot(min(high[0] - nominal[k, 0], 0.0),
                                  min(high[1] - nominal[k, 1], 0.0)), cap)  # fmt: skip
        down = min(gamma * np.hypot(min(nominal[k, 0] - low[0], 0.0),
                                    min(nominal[k, 1] - low[1], 0.0)), cap)  # fmt: skip
        value = -lam * (sum_c[k] - up - down) + 0.5 * sigma * (sum_c2[k] + up**2 + down**2)
        out[k] = 0.0 - min(value, cap)
    return out


@njit(cache=True)
def linear_rows(
    robot: np.ndarray,
    cell: np.ndarray,
    h: np.ndarray,
    h_next: np.ndarray,
    jacobian: np.ndarray,
    a_lin: np.ndarray,
    by_robot: bool,
    alpha: float,
    no_worse: bool,
    low: np.ndarray,
    high: np.ndarray,
    prune: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of :func:`cbfqp.qp.linearise` in one pass: ``index [2, M']`` int64 (robot and
    cell of the kept rows), ``G [M', 3]`` = ``(-J_v, -J_w, -1)`` and ``b [M']`` =
    ``h_next - J a_lin - required_next(h)`` (m). ``a_lin`` is ``[1, 2]`` (one action), ``[M, 2]``
    (one per row) or, with ``by_robot``, ``[N, 2]`` (one per robot). With ``prune`` a row is
    dropped when ``sum_k max(g_k low_k, g_k high_k) <= b`` (it holds over the whole box)."""
    m = robot.shape[0]
    keep = np.empty(m, np.int64)
    b_all = np.empty(m)
    kept = 0
    for i in range(m):
        if by_robot:
            a = robot[i]
        elif a_lin.shape[0] == 1:
            a = 0
        else:
            a = i
        jv, jw = jacobian[i, 0], jacobian[i, 1]
        b = h_next[i] - (jv * a_lin[a, 0] + jw * a_lin[a, 1])
        b -= _required(h[i], alpha, no_worse)
        if prune:
            gv, gw = -jv, -jw
            worst = max(gv * low[0], gv * high[0]) + max(gw * low[1], gw * high[1])
            if worst <= b:
                continue
        keep[kept] = i
        b_all[kept] = b
        kept += 1
    index = np.empty((2, kept), np.int64)
    G = np.empty((kept, 3))
    for r in range(kept):
        i = keep[r]
        index[0, r] = robot[i]
        index[1, r] = cell[i]
        G[r, 0] = -jacobian[i, 0]
        G[r, 1] = -jacobian[i, 1]
        G[r, 2] = -1.0
    return index, G, b_all[:kept].copy()


@njit(cache=True)
def kept_rows(
    G: np.ndarray, b: np.ndarray, x: tuple[float, float, float], duals: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bool ``[M]``: rows of ``G x <= b`` (``G [M, 3]``) within ``tol (1 + |b|)`` of equality at
    ``x``; and ``duals [M]`` clipped below at 0 (empty when ``duals`` is: unknown)."""
    m = b.shape[0]
    tight = np.empty(m, np.bool_)
    for r in range(m):
        gx = G[r, 0] * x[0] + G[r, 1] * x[1] + G[r, 2] * x[2]
        tight[r] = b[r] - gx <= tol * (1.0 + abs(b[r]))
    clipped = np.empty(duals.shape[0])
    for r in range(duals.shape[0]):
        clipped[r] = max(duals[r], 0.0)
    return tight, clipped


@njit(cache=True)
def daqp_bounds(
    lb: np.ndarray, ub: np.ndarray, h: np.ndarray, no_lower: float
) -> tuple[np.ndarray, np.ndarray]:
    """DAQP's ``(bupper, blower)`` ``[n + M]``: the simple bounds ``ub``, ``lb [n]``, then the
    rows ``G x <= h`` with lower side ``no_lower``."""
    n, m = lb.shape[0], h.shape[0]
    upper = np.empty(n + m)
    lower = np.full(n + m, no_lower)
    upper[:n] = ub
    upper[n:] = h
    lower[:n] = lb
    return upper, lower
