"""The bilateral loop: both sides' PIs closed through each other's references, on one network.

A scheme's two local loops are not independent in contact: each one's reference is the other
side's measured variable (fourchannel.py: tau_m = Cm (C2 T_s - T_m) + ..., tau_s = Cs (C3 T_m -
T_s) + ...), so a pair of loops that are each well damped can still make a bilateral loop that
drifts or oscillates (flux-flux: nothing fixes the common mode but the finger's and the object's
physics). Margins of the local loops (design.py) are necessary, not sufficient; this module
checks the whole closed loop of one scheme in contact with one object:

    x' = A x + b_m i_m + b_s i_s                      the simulator's network (loops.network),
                                                      the Peltier terms linearised (loops.py)
    e_m = C2 T_s + C4 phi_s - y_m,   e_s = C3 T_m + C1 phi_m - y_s     (measured, sensor gains)
    z' = e,   v = kp e + ki z,   tau_d i' = sign v - i                (PI; the loop's 1.5-period
                                                      delay as a first-order lag tau_d = 1.5/rate)

and calls it stable when every eigenvalue has a real part below -1e-6 1/s (the slowest physical
mode, the heat sinks', is ~-1e-4 1/s). In flux-flux and temperature-temperature e_m = -e_s, so
z_m + z_s is conserved: an exact zero eigenvalue (|lambda| < 1e-8, ~1e-14 numerically) that
neither grows nor reaches the temperatures' stability; it is left out.

`coupled_scale` finds the largest common factor s <= 1 on both loops' gains for which the
bilateral loop is stable at 2 s on every catalogue object in both drive directions: a gain
margin of 2 of the bilateral loop, bench/gain_sweep.py's "gains doubled" criterion, here from
eigenvalues instead of 10 s simulations. (It is a linear check: the sweep's "drift" - the display
still moving after 8 s on copper - is a rendering property it does not see; proposal.py keeps
the flux loops at the sweep's validated loop gain for that reason.)
"""

from __future__ import annotations

import math

import numpy as np

from drivers.sim.assembly import _O, PlantConfig
from drivers.sim.materials import MATERIALS
from server.control.fourchannel import Channels
from server.control.pid import PIDGains
from server.tuning.loops import LOOP_SPECS, OBJECTS, current_input, network, output_row
from server.tuning.sidemodel import FloatArray

STABLE_BELOW = -1e-6
INVARIANT_EIG = 1e-8
#: (master, slave) held currents of the checks, A: a warm finger on a cold object and the reverse.
DIRECTIONS = ((1.0, -1.0), (-1.0, 1.0))


def scheme_loops(channels: Channels) -> tuple[str, str]:
    """The master's and the slave's loop in contact (schemes.py's table)."""
    return (
        "master_temp" if channels.c2 else "master_flux",
        "slave_temp" if channels.c3 else "slave_flux",
    )


def closed_loop_matrix(
    cfg: PlantConfig,
    material: str,
    channels: Channels,
    master: PIDGains,
    slave: PIDGains,
    currents_a: tuple[float, float],
    rate_hz: float,
) -> FloatArray:
    """The bilateral loop's state matrix (module docstring), contact with `material`."""
    a, _b, out, lay = network(cfg, MATERIALS[material], True)
    a, b_m = current_input(cfg, a, lay, "master", currents_a[0])
    a, b_s = current_input(cfg, a, lay, "slave", currents_a[1])
    t_m, t_s = out[_O["T_display_c"]], out[_O["T_robot_c"]]
    f_m = output_row(cfg, out, "flux_sensor_master_w")
    f_s = output_row(cfg, out, "flux_sensor_slave_w")
    m_loop, s_loop = scheme_loops(channels)
    y_m = t_m if m_loop == "master_temp" else f_m
    y_s = t_s if s_loop == "slave_temp" else f_s
    e_m = channels.c2 * t_s + channels.c4 * f_s - y_m
    e_s = channels.c3 * t_m + channels.c1 * f_m - y_s
    sg_m, sg_s = LOOP_SPECS[m_loop][1], LOOP_SPECS[s_loop][1]
    n = a.shape[0]
    tau = 1.5 / rate_hz
    big = np.zeros((n + 4, n + 4))
    iz_m, iz_s, ii_m, ii_s = n, n + 1, n + 2, n + 3
    big[:n, :n] = a
    big[:n, ii_m] = b_m
    big[:n, ii_s] = b_s
    big[iz_m, :n] = e_m
    big[iz_s, :n] = e_s
    big[ii_m, :n] = sg_m * master.kp * e_m / tau
    big[ii_m, iz_m] = sg_m * master.ki / tau
    big[ii_m, ii_m] = -1.0 / tau
    big[ii_s, :n] = sg_s * slave.kp * e_s / tau
    big[ii_s, iz_s] = sg_s * slave.ki / tau
    big[ii_s, ii_s] = -1.0 / tau
    return big


def slowest_mode(
    cfg: PlantConfig,
    channels: Channels,
    master: PIDGains,
    slave: PIDGains,
    rate_hz: float,
    materials: tuple[str, ...] = OBJECTS,
) -> tuple[float, str]:
    """The largest eigenvalue real part over objects and directions, and where (1/s)."""
    worst, where = -math.inf, ""
    for material in materials:
        for cur in DIRECTIONS:
            mat = closed_loop_matrix(cfg, material, channels, master, slave, cur, rate_hz)
            ev = np.linalg.eigvals(mat)
            ev = ev[np.abs(ev) > INVARIANT_EIG]  # the conserved integrator sum, see above
            re = float(np.max(ev.real))
            if re > worst:
                worst, where = re, f"{material}, currents {cur[0]:+g}/{cur[1]:+g} A"
    return worst, where


def _scaled(g: PIDGains, s: float) -> PIDGains:
    return PIDGains(kp=g.kp * s, ki=g.ki * s, kd=g.kd * s, tau_d_s=g.tau_d_s)


def coupled_scale(
    cfg: PlantConfig,
    channels: Channels,
    master: PIDGains,
    slave: PIDGains,
    rate_hz: float,
    margin: float = 2.0,
    materials: tuple[str, ...] = OBJECTS,
) -> tuple[float, float, str]:
    """(s, margin reached, worst case): the largest s <= 1 with the loop stable at margin x s
    (module docstring); s = 0 when even a tiny gain is unstable."""

    def stable(s: float) -> bool:
        re, _ = slowest_mode(
            cfg, channels, _scaled(master, s), _scaled(slave, s), rate_hz, materials
        )
        return re < STABLE_BELOW

    if stable(margin):
        s = 1.0
    else:
        lo, hi = -12.0, 0.0  # log2 of s
        if not stable(margin * 2.0**lo):
            return 0.0, 0.0, slowest_mode(cfg, channels, master, slave, rate_hz, materials)[1]
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            if stable(margin * 2.0**mid):
                lo = mid
            else:
                hi = mid
        s = 2.0**lo
    # the margin reached: how far above s the loop stays stable (up to ~8x, steps of 1.5)
    reached, k = margin, margin
    while k < 8.0 and stable(s * k * 1.5):
        k *= 1.5
        reached = k
    _, where = slowest_mode(
        cfg, channels, _scaled(master, s), _scaled(slave, s), rate_hz, materials
    )
    return s, reached, where
