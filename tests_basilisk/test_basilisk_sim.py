"""The Basilisk adapter in Basilisk itself (docs/basilisk.md): its MRP functions against
Basilisk's, the module in a Basilisk simulation, and the docking example closing to contact.

These need Basilisk (``bsk``), whose wheel caps numpy, matplotlib, pandas and pillow below
the versions the project pins, so they run in an environment of their own: ``make
test-basilisk`` builds ``.venv-bsk`` and runs them with tests/test_basilisk.py. They are not
part of ``make test`` (they would fail there on the missing import, not skip)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from avgsim.interfaces import basilisk as bsk

#: sensor (and target) axes of a Hill-aligned body: +X along +y, +Y along +z, +Z along +x
R_SH = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def test_the_mrp_functions_agree_with_basilisks():
    from Basilisk.utilities import RigidBodyKinematics as rbk

    rng = np.random.default_rng(7)
    for _ in range(20):
        s = rng.uniform(-1, 1, 3)
        s *= rng.uniform(0, 1) / np.linalg.norm(s)
        np.testing.assert_allclose(bsk.dcm_from_mrp(s), rbk.MRP2C(s), atol=1e-12)
        np.testing.assert_allclose(bsk.mrp_from_dcm(rbk.MRP2C(s)), rbk.C2MRP(rbk.MRP2C(s)),
                                   atol=1e-12)  # fmt: skip


def test_the_module_in_a_basilisk_simulation():
    """Two free spacecraft at rest 20 m apart on y (no gravity), the module in a 20 Hz task
    for 3 s: it writes an OpNav message every 0.2 s in Track, the chaser's centre 19 m
    behind the target frame's origin (r_BN_N (0, -19, 0) within 1 cm), tagged 0.05 s before
    it was written, and the relative attitude [BT] = R_SH^T; unlinked inputs are refused."""
    from Basilisk.simulation import spacecraft
    from Basilisk.utilities import SimulationBaseClass, macros

    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("p")
    proc.addTask(sim.CreateNewTask("dyn", macros.sec2nano(0.05)), 20)
    proc.addTask(sim.CreateNewTask("fsw", macros.sec2nano(0.05)), 10)
    scs = []
    for name, r in (("chaser", [0.0, -20.0, 0.0]), ("target", [0.0, 0.0, 0.0])):
        sc = spacecraft.Spacecraft()
        sc.ModelTag = name
        sc.hub.r_CN_NInit = r
        sc.hub.v_CN_NInit = [0.0, 0.0, 0.0]
        sim.AddModelToTask("dyn", sc)
        scs.append(sc)
    module = bsk.AvgsimSensorModule(
        bsk.in_process_client("drawn"), bsk.Mount(R_SH, [0, 0.3, 0.1]), bsk.Mount(R_SH, [0, -1, 0])
    )
    module.chaserStateInMsg.subscribeTo(scs[0].scStateOutMsg)
    module.targetStateInMsg.subscribeTo(scs[1].scStateOutMsg)
    sim.AddModelToTask("fsw", module)
    rec = module.opNavOutMsg.recorder()
    sim.AddModelToTask("fsw", rec)
    sim.InitializeSimulation()
    sim.ConfigureStopTime(macros.sec2nano(3.0))
    sim.ExecuteSimulation()

    op, att = module.opNavOutMsg.read(), module.attOutMsg.read()
    assert op.valid == 1 and module.adapter.mode == "track"
    np.testing.assert_allclose(op.r_BN_N, [0.0, -19.0, 0.0], atol=0.01)
    valid = rec.valid == 1
    written = rec.timesWritten()[valid] * 1e-9
    np.testing.assert_allclose(rec.timeTag[valid], written - 0.05, atol=1e-9)
    np.testing.assert_allclose(np.diff(np.unique(written)), 0.2, atol=1e-9)
    assert len(np.unique(written)) >= 12
    np.testing.assert_allclose(bsk.dcm_from_mrp(att.sigma_BN), R_SH.T, atol=0.005)

    unlinked = SimulationBaseClass.SimBaseClass()
    unlinked.CreateNewProcess("p").addTask(unlinked.CreateNewTask("t", macros.sec2nano(0.1)))
    unlinked.AddModelToTask("t", bsk.AvgsimSensorModule(client=object()))
    with pytest.raises(RuntimeError):
        unlinked.InitializeSimulation()


def test_the_basilisk_docking_example_reaches_contact(tmp_path, capsys):
    """scripts/basilisk_docking.py from 4 m (port to port): contact, the closing speed there
    braked to 0.05-0.07 m/s, the lateral miss under 5 mm, a Track solution every second
    cycle, and its CSV and PNG written."""
    import csv
    import json

    path = Path(__file__).resolve().parent.parent / "scripts" / "basilisk_docking.py"
    spec = importlib.util.spec_from_file_location("basilisk_docking", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--start", "4", "--out", str(tmp_path), "--max-time", "80"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["contact"] and 0.05 <= summary["final_closing_m_s"] <= 0.07
    assert summary["final_lateral_m"] < 0.005
    assert summary["tracked_cycles"] >= summary["cycles"] // 2 - 2
    with open(tmp_path / "docking.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == summary["cycles"] and (tmp_path / "docking.png").stat().st_size > 0
