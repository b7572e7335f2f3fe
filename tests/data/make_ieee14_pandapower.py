"""pandapower's WLS state estimation on the IEEE 14-bus grid, as test answers.

    python tests/data/make_ieee14_pandapower.py   # in an environment with pandapower

Writes tests/data/ieee14_pandapower.json: the grid as pandapower models it (its internal
per-unit bus and branch arrays, and its bus admittance matrix), 82 measurements (every
bus's V, P and Q injection; every branch's P and Q at its from side), noisy draws of
them and pandapower's answers for each: the estimated V and θ, the χ² statistic
J = rᵀ R⁻¹ r at the estimate, and its largest normalized residual; and three draws
with a gross error (a flow, an injection, a voltage reading) with the readings that
`remove_bad_data` removes. The suite reads the file; it never needs pandapower.

Conventions written to the file are scs_jax's (`scs_jax.examples.ac_grid`): per unit of
the system base, injections positive for generation, angles in radians.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pandapower as pp
import pandapower.networks as pn
from pandapower.estimation.state_estimation import StateEstimation
from pandapower.pypower.idx_brch import BR_B, BR_R, BR_X, F_BUS, SHIFT, T_BUS, TAP
from pandapower.pypower.idx_bus import BS, GS
from pandapower.pypower.makeYbus import makeYbus

SIGMA = {"v": 0.004, "p": 0.01, "q": 0.01, "pf": 0.008, "qf": 0.008}  # per unit
DRAWS = 20
GROSS = 20.0  # σ


def main() -> None:
    logging.disable(logging.WARNING)
    net = pn.case14()
    pp.runpp(net, calculate_voltage_angles=True)
    ppc = net._ppc
    base = float(ppc["baseMVA"])
    bus, branch = np.real(ppc["bus"]), np.real(ppc["branch"])
    Y = makeYbus(base, ppc["bus"], ppc["branch"])[0].toarray()
    bus_of = {int(b): int(net._pd2ppc_lookups["bus"][b]) for b in net.bus.index}
    lines = net._pd2ppc_lookups["branch"]["line"][0]
    trafos = net._pd2ppc_lookups["branch"]["trafo"][0]
    slack = bus_of[int(net.ext_grid.bus.iloc[0])]

    # (kind, element in scs_jax's numbering, pandapower element type, index, side, true)
    meas = []
    shunt_p = net.res_shunt.p_mw.groupby(net.shunt.bus).sum()
    shunt_q = net.res_shunt.q_mvar.groupby(net.shunt.bus).sum()
    for b in net.bus.index:
        i = bus_of[int(b)]
        res = net.res_bus.loc[b]
        meas.append(("v", i, "bus", int(b), None, float(res.vm_pu)))
        # pandapower's bus powers are loads (positive = consumption) and count the bus's
        # shunts, which the admittance matrix holds: the injection is minus the rest
        p = float(res.p_mw) - float(shunt_p.get(b, 0.0))
        q = float(res.q_mvar) - float(shunt_q.get(b, 0.0))
        meas.append(("p", i, "bus", int(b), None, -p / base))
        meas.append(("q", i, "bus", int(b), None, -q / base))
    for k in net.line.index:
        res = net.res_line.loc[k]
        meas.append(("pf", lines + int(k), "line", int(k), "from", float(res.p_from_mw) / base))
        meas.append(("qf", lines + int(k), "line", int(k), "from", float(res.q_from_mvar) / base))
    for k in net.trafo.index:
        res = net.res_trafo.loc[k]
        meas.append(("pf", trafos + int(k), "trafo", int(k), "hv", float(res.p_hv_mw) / base))
        meas.append(("qf", trafos + int(k), "trafo", int(k), "hv", float(res.q_hv_mvar) / base))
    truth = np.array([m[5] for m in meas])
    sigma = np.array([SIGMA[m[0]] for m in meas])
    names = [f"{m[0]}_{m[1]}" for m in meas]

    def estimate(z, bad_data=False):
        net.measurement = net.measurement.iloc[0:0]
        for (kind, _, etype, idx, side, _), value, sd in zip(meas, z, sigma, strict=True):
            scale = 1.0 if kind == "v" else base
            sign = -1.0 if etype == "bus" and kind != "v" else 1.0
            pp.create_measurement(
                net, kind[0], etype, sign * value * scale, sd * scale, idx, side=side
            )
        se = StateEstimation(net)
        if bad_data:
            se.perform_rn_max_test(None, None, True, 3.0)
            kept = set(net.measurement.index)
            return [names[j] for j in range(len(meas)) if j not in kept]
        out = se.estimate()
        r = np.ravel(np.asarray(se.solver.r))
        R_inv = np.asarray(
            se.solver.R_inv.toarray() if hasattr(se.solver.R_inv, "toarray") else se.solver.R_inv
        )
        R_inv = np.diag(R_inv) if R_inv.ndim == 1 else R_inv
        J = float(r @ R_inv @ r)
        R = np.linalg.inv(R_inv)
        H = np.asarray(se.solver.H.toarray() if hasattr(se.solver.H, "toarray") else se.solver.H)
        Gm = np.asarray(
            se.solver.Gm.toarray() if hasattr(se.solver.Gm, "toarray") else se.solver.Gm
        )
        omega = np.diag(R - H @ np.linalg.inv(Gm) @ H.T)
        rn = np.abs(r) / np.sqrt(np.abs(omega))
        worst = names[int(se.solver.pp_meas_indices[int(np.argmax(rn))])]
        res = net.res_bus_est.loc[list(bus_of)]
        order = np.argsort([bus_of[b] for b in bus_of])
        return {
            "success": bool(out["success"]),
            "iterations": int(out["num_iterations"]),
            "v": res.vm_pu.to_numpy()[order].tolist(),
            "theta": np.deg2rad(res.va_degree.to_numpy()[order]).tolist(),
            "J": J,
            "largest_normalized_residual": worst,
            "rn_max": float(rn.max()),
        }

    rng = np.random.default_rng(14)
    draws = truth + sigma * rng.standard_normal((DRAWS, truth.size))
    answers = [estimate(z) for z in draws]
    gross = []
    for name in ("pf_2", "p_3", "v_8"):
        z = draws[0].copy()
        z[names.index(name)] += GROSS * sigma[names.index(name)]
        gross.append({"reading": name, "readings": z.tolist(), **estimate(z)})
        gross[-1]["removed"] = estimate(z, bad_data=True)
    data = {
        "source": "pandapower.networks.case14(); pandapower.estimation (WLS), pandapower "
        + pp.__version__,
        "base_mva": base,
        "slack": slack,
        "n_buses": int(bus.shape[0]),
        "shunt": [[float(g) / base, float(b) / base] for g, b in bus[:, [GS, BS]]],
        "branches": [
            [int(b[F_BUS]), int(b[T_BUS]), b[BR_R], b[BR_X], b[BR_B], b[TAP], b[SHIFT]]
            for b in branch
        ],
        "ybus": [np.real(Y).tolist(), np.imag(Y).tolist()],
        "measurements": [[m[0], m[1], s] for m, s in zip(meas, sigma, strict=True)],
        "truth": truth.tolist(),
        "draws": draws.tolist(),
        "answers": answers,
        "gross": gross,
    }
    out = Path(__file__).with_name("ieee14_pandapower.json")
    out.write_text(json.dumps(data, indent=1) + "\n")
    print(out, len(meas), "measurements;", sum(a["success"] for a in answers), "estimates")


if __name__ == "__main__":
    main()
