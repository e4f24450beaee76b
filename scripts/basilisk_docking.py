"""A docking approach in Basilisk closed on the simulated sensor's measurements
(docs/basilisk.md).

    python scripts/basilisk_docking.py [--server tcp://127.0.0.1:5555]
        [--frames drawn|rendered] [--start 100] [--out basilisk-docking-out]

Needs Basilisk (``pip install bsk``). Two ``spacecraft.Spacecraft`` in a 400 km circular
orbit (51.6 deg) under Earth's point-mass gravity (``simIncludeGravBody``): the target, and
the chaser ``--start`` metres behind it on V-bar (port to port). Both hold their Hill frame
(x radial, y along-track, z orbit normal): each spins at the orbit rate about its orbit
normal, a principal axis. The chaser's sensor (``avgsim.interfaces.basilisk.AvgsimSensorModule``)
looks along +y at the target's reflectors; a guidance module flies the chaser's
``extForceTorque`` on the sensor's solutions (its ``opNavOutMsg`` and ``attOutMsg``), the
chaser's own attitude and orbit (its state message, standing for a star tracker and GPS)
turning them into Hill-frame positions of its docking port relative to the target's.

The guidance law is ``scripts/docking_example.py``'s (PD on the lateral offset with the
Clohessy-Wiltshire accelerations of the estimate cancelled, 0.05 m/s^2 per axis, the
velocity from an alpha-beta filter on the solutions) with a closing speed that brakes to
contact: ``min(1, 0.05 + 0.04 d)`` m/s at a port separation of ``d`` metres. It ends at
contact (the ports meet) or after ``--max-time`` seconds. Writes ``docking.csv`` and
``docking.png`` (docking_example's columns and figure, with the ports' relative position
as ``r_*``) and prints the final range, closing speed and lateral miss.
"""

import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

#: the chaser's body (Hill-aligned): docking port on its +y face, the sensor 0.7 m behind
#: the port plane and 0.25 m above the port's axis (radial), boresight along +y
CHASER_PORT_B = np.array([0.0, 1.0, 0.0])
SENSOR_B = np.array([0.25, 0.3, 0.0])
#: the target's body: docking port on its -y face, the reflectors' frame beside it, 0.25 m
#: radial, in the port's plane (so the sensor reads 0.7 m range at contact)
TARGET_PORT_B = np.array([0.0, -1.0, 0.0])
TARGET_FRAME_B = np.array([0.25, -1.0, 0.0])
V_MAX, V_CONTACT, K_BRAKE = 1.0, 0.05, 0.04  # m/s, m/s, 1/s
MASS_KG = 500.0
ALT_M, INCL_DEG = 400e3, 51.6
LOST_AFTER_S = 1.0  # no valid solution for this long: the command goes to zero


def _docking_example():
    """scripts/docking_example.py as a module (its guidance law, constants and figure)."""
    path = Path(__file__).resolve().parent / "docking_example.py"
    spec = importlib.util.spec_from_file_location("docking_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


DOCKING = _docking_example()


def contact_guidance(r, v, n):
    """docking_example's law (lateral PD, CW accelerations cancelled, limited per axis) with
    the closing speed braking to ``V_CONTACT`` at contact: ``r`` the chaser's port relative
    to the target's (Hill frame, the chaser at -y), ``v`` its rate."""
    a = DOCKING.guidance(r, v, n)
    d = max(-float(r[1]), 0.0)
    v_close = min(V_MAX, V_CONTACT + K_BRAKE * d)
    a[1] = np.clip(0.4 * (v_close - v[1]) + 2 * n * v[0], -DOCKING.A_MAX, DOCKING.A_MAX)
    return a


class AlphaBeta:
    """docking_example's alpha-beta filter (alpha 0.5, beta 0.3), on each solution's own
    epoch: ``update(t, z)`` with a measured position at time ``t``, ``at(t)`` the
    position and velocity propagated to ``t``."""

    def __init__(self, alpha=0.5, beta=0.3):
        self.alpha, self.beta = alpha, beta
        self.t = self.r = None
        self.v = np.zeros(3)

    def update(self, t, z):
        if self.r is None:
            self.t, self.r = t, np.asarray(z, float)
            return
        dt = t - self.t
        pred = self.r + self.v * dt
        res = z - pred
        self.t, self.r, self.v = t, pred + self.alpha * res, self.v + self.beta * res / dt

    def at(self, t):
        return self.r + self.v * (t - self.t), self.v


def _guidance_class():
    from Basilisk.architecture import messaging, sysModel
    from Basilisk.utilities import orbitalMotion

    from avgsim.interfaces.basilisk import dcm_from_mrp

    class DockingGuidance(sysModel.SysModel):
        """Reads the sensor's opNav and att messages and the chaser's state; writes the
        chaser's body-frame force command (``CmdForceBodyMsg``)."""

        def __init__(self, mass_kg, port_B, target_port_T):
            super().__init__()
            self.ModelTag = "dockingGuidance"
            self.opNavInMsg = messaging.OpNavMsgReader()
            self.attInMsg = messaging.NavAttMsgReader()
            self.chaserStateInMsg = messaging.SCStatesMsgReader()
            self.cmdForceOutMsg = messaging.CmdForceBodyMsg()
            self.mass_kg, self.port_B, self.target_port_T = mass_kg, port_B, target_port_T
            self.filter = AlphaBeta()
            self.a_H = np.zeros(3)
            self.time_s = 0.0

        def Reset(self, CurrentSimNanos):
            self.filter = AlphaBeta()
            self.a_H = np.zeros(3)
            self.cmdForceOutMsg.write(messaging.CmdForceBodyMsgPayload(), CurrentSimNanos,
                                      self.moduleID)  # fmt: skip

        def UpdateState(self, CurrentSimNanos):
            t = self.time_s = CurrentSimNanos * 1e-9
            sc, op = self.chaserStateInMsg(), self.opNavInMsg()
            r_N, v_N = np.array(sc.r_BN_N), np.array(sc.v_BN_N)
            C_BN = dcm_from_mrp(np.array(sc.sigma_BN))
            HN = orbitalMotion.hillFrame(r_N, v_N)
            n = np.linalg.norm(np.cross(r_N, v_N)) / (r_N @ r_N)
            if op.valid and (self.filter.t is None or op.timeTag > self.filter.t + 1e-9):
                # chaser port relative to the target's: the measured chaser-body position
                # relative to the target frame, the port lever arms (the target's through
                # the measured relative attitude [BT])
                C_BT = dcm_from_mrp(np.array(self.attInMsg().sigma_BN))
                r_B = np.array(op.r_BN_B) + self.port_B - C_BT @ self.target_port_T
                self.filter.update(op.timeTag, HN @ C_BN.T @ r_B)
            if self.filter.t is None or t - self.filter.t > LOST_AFTER_S:
                self.a_H = np.zeros(3)
            else:
                self.a_H = contact_guidance(*self.filter.at(t), n)
            cmd = messaging.CmdForceBodyMsgPayload()
            cmd.forceRequestBody = (self.mass_kg * C_BN @ HN.T @ self.a_H).tolist()
            self.cmdForceOutMsg.write(cmd, CurrentSimNanos, self.moduleID)

    return DockingGuidance


def build(client, *, start=100.0, seed=0, dyn_step=0.05, fsw_step=0.1):
    """The Basilisk simulation: returns a dict of its parts (sim, chaser, target, sensor,
    guidance, HN0 and the Earth's mu)."""
    from Basilisk.simulation import extForceTorque, spacecraft
    from Basilisk.utilities import SimulationBaseClass, macros, orbitalMotion, simIncludeGravBody

    from avgsim.interfaces.basilisk import AvgsimSensorModule, Mount, mrp_from_dcm

    R_body_hill = np.eye(3)  # both bodies hold their Hill frame
    R_sensor_body = DOCKING.R_SENSOR_HILL @ R_body_hill.T  # boresight +y, +Y along +z
    sensor_mount = Mount(R_sensor_body, SENSOR_B)
    target_mount = Mount(R_sensor_body, TARGET_FRAME_B)  # the target's X along +y

    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("dynamics")
    proc.addTask(sim.CreateNewTask("dyn", macros.sec2nano(dyn_step)), 20)
    proc.addTask(sim.CreateNewTask("fsw", macros.sec2nano(fsw_step)), 10)

    grav = simIncludeGravBody.gravBodyFactory()
    earth = grav.createEarth()
    earth.isCentralBody = True
    oe = orbitalMotion.ClassicElements()
    oe.a, oe.e, oe.i = 6378.1363e3 + ALT_M, 0.0, math.radians(INCL_DEG)
    oe.Omega, oe.omega, oe.f = math.radians(30.0), 0.0, math.radians(10.0)
    r_T, v_T = (np.array(x) for x in orbitalMotion.elem2rv(earth.mu, oe))
    HN = orbitalMotion.hillFrame(r_T, v_T)
    n = np.linalg.norm(np.cross(r_T, v_T)) / (r_T @ r_T)

    rng = np.random.default_rng(seed)
    port_H = np.array([0.3, -start, -0.2]) + rng.normal(0.0, 0.05, 3)
    rho_H = TARGET_PORT_B - CHASER_PORT_B + port_H  # chaser CoM relative to the target's
    r_C = r_T + HN.T @ rho_H
    v_C = v_T + HN.T @ np.cross([0.0, 0.0, n], rho_H)  # at rest in the Hill frame

    bodies = {}
    for name, r, v in (("target", r_T, v_T), ("chaser", r_C, v_C)):
        sc = spacecraft.Spacecraft()
        sc.ModelTag = name
        sc.hub.mHub = MASS_KG
        sc.hub.IHubPntBc_B = np.diag([400.0, 300.0, 450.0]).tolist()
        sc.hub.r_CN_NInit = r.tolist()
        sc.hub.v_CN_NInit = v.tolist()
        sc.hub.sigma_BNInit = mrp_from_dcm(R_body_hill @ HN).tolist()
        sc.hub.omega_BN_BInit = [0.0, 0.0, n]  # the Hill frame's rate, about body z
        grav.addBodiesTo(sc)
        sim.AddModelToTask("dyn", sc, 10)
        bodies[name] = sc

    thrust = extForceTorque.ExtForceTorque()
    thrust.ModelTag = "chaserThrust"
    bodies["chaser"].addDynamicEffector(thrust)
    sim.AddModelToTask("dyn", thrust, 5)

    sensor = AvgsimSensorModule(client, sensor_mount, target_mount)
    sensor.chaserStateInMsg.subscribeTo(bodies["chaser"].scStateOutMsg)
    sensor.targetStateInMsg.subscribeTo(bodies["target"].scStateOutMsg)
    sim.AddModelToTask("fsw", sensor, 20)

    port_T = target_mount.R_frame_body @ (TARGET_PORT_B - TARGET_FRAME_B)
    guidance = _guidance_class()(MASS_KG, CHASER_PORT_B, port_T)
    guidance.opNavInMsg.subscribeTo(sensor.opNavOutMsg)
    guidance.attInMsg.subscribeTo(sensor.attOutMsg)
    guidance.chaserStateInMsg.subscribeTo(bodies["chaser"].scStateOutMsg)
    thrust.cmdForceBodyInMsg.subscribeTo(guidance.cmdForceOutMsg)
    sim.AddModelToTask("fsw", guidance, 10)
    sim.InitializeSimulation()
    return {"sim": sim, "sensor": sensor, "guidance": guidance, "mu": earth.mu, **bodies}


def ports_hill(parts):
    """The truth: the chaser's port relative to the target's in the target's Hill frame
    (position, and the rate of the bodies' centres, both bodies being Hill-fixed)."""
    from Basilisk.utilities import orbitalMotion

    from avgsim.interfaces.basilisk import dcm_from_mrp

    t, c = parts["target"].scStateOutMsg.read(), parts["chaser"].scStateOutMsg.read()
    r_t, v_t, r_c, v_c = (np.array(x) for x in (t.r_BN_N, t.v_BN_N, c.r_BN_N, c.v_BN_N))
    HN = orbitalMotion.hillFrame(r_t, v_t)
    p_c = r_c + dcm_from_mrp(np.array(c.sigma_BN)).T @ CHASER_PORT_B
    p_t = r_t + dcm_from_mrp(np.array(t.sigma_BN)).T @ TARGET_PORT_B
    _, rho_dot = orbitalMotion.rv2hill(r_t, v_t, r_c, v_c)
    return HN @ (p_c - p_t), np.asarray(rho_dot)


def fly(client, *, start=100.0, max_time=300.0, seed=0):
    """Run the approach to contact; return the per-cycle rows (docking_example's columns)."""
    from Basilisk.utilities import macros

    parts = build(client, start=start, seed=seed)
    sim, sensor, guidance = parts["sim"], parts["sensor"], parts["guidance"]
    rows, t, last_tag, range_prev = [], 0.0, None, None
    while t < max_time:
        t = round(t + 0.1, 9)
        sim.ConfigureStopTime(macros.sec2nano(t))
        sim.ExecuteSimulation()
        r, v = ports_hill(parts)
        truth_range = float(np.linalg.norm(sensor.adapter.truth[1]))
        sol = sensor.solution
        new = sol is not None and sol.valid and sol.time_s != last_tag
        last_tag = sol.time_s if new else last_tag
        f = guidance.filter
        rows.append(
            {
                "time_s": t,
                "mode": sensor.adapter.mode,
                **{f"r_{k}_m": r[i] for i, k in enumerate("xyz")},
                **{f"v_{k}_m_s": v[i] for i, k in enumerate("xyz")},
                **{
                    f"r_est_{k}_m": (np.nan if f.t is None else f.at(t)[0][i])
                    for i, k in enumerate("xyz")
                },
                "range_m": truth_range,
                "range_est_m": sol.range if new else np.nan,
                # the truth a solution refers to: the middle of its pair's exposures
                "range_epoch_m": 0.5 * (truth_range + (range_prev or truth_range)),
                **{f"a_{k}_m_s2": guidance.a_H[i] for i, k in enumerate("xyz")},
                "separation_m": -float(r[1]),
            }
        )
        range_prev = truth_range
        if -r[1] <= 0.0:  # the ports meet
            break
    return rows


def main(argv=None):
    p = DOCKING.arguments(__doc__.split("\n\n")[0], max_time=300.0, out="basilisk-docking-out")
    args = p.parse_args(argv)
    client = DOCKING.client_of(args)
    wall = time.perf_counter()
    rows = fly(client, start=args.start, max_time=args.max_time, seed=args.seed)
    wall = time.perf_counter() - wall
    client.close()
    DOCKING.write(rows, args.out)
    last = rows[-1]
    summary = {
        "cycles": len(rows),
        "time_s": round(last["time_s"], 1),
        "contact": last["separation_m"] <= 0.0,
        "final_separation_m": round(last["separation_m"], 4),
        "final_range_m": round(last["range_m"], 3),
        "final_closing_m_s": round(last["v_y_m_s"], 4),
        "final_lateral_m": round(math.hypot(last["r_x_m"], last["r_z_m"]), 4),
        "tracked_cycles": int(sum(np.isfinite(r["range_est_m"]) for r in rows)),
        "wall_s": round(wall, 1),
    }
    print(json.dumps(summary))
    return 0 if summary["contact"] else 1


if __name__ == "__main__":
    sys.exit(main())
