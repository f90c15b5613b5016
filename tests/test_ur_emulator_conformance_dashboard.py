"""ur_rtde 1.6.5 against the emulator: the rows of DashboardClient, ``shutdown`` last
(docs/ur-rtde-conformance.md; the other rows are in the other ``test_ur_emulator_conformance_*.py``).
"""

from __future__ import annotations

import time

import pytest
import ur_conformance as conformance
from ur_conformance import UNLOCK_S, _eventually, _once

pytestmark = pytest.mark.network
cell, x = conformance.cell, conformance.x  # fixtures: this module's emulator and clients; x restores them per row

DASHBOARD: dict[str, object] = {}


# ==================================================================== DashboardClient
def _dash(x, name):
    d = x.d
    simple = {"polyscopeVersion": lambda v: v == "5.11.1.108318",  # the client keeps the version number
              "getSerialNumber": str.isdigit, "getRobotModel": lambda v: v == "UR5",
              "isInRemoteControl": lambda v: v is True, "robotmode": lambda v: v == "Robotmode: RUNNING",
              "safetymode": lambda v: v == "Safetymode: NORMAL", "safetystatus": lambda v: v == "Safetystatus: NORMAL",
              "programState": lambda v: v == "PLAYING rtde_control", "running": lambda v: v is True,
              "getLoadedProgram": lambda v: v == "No program loaded", "isProgramSaved": lambda v: v is False,
              "isConnected": lambda v: v is True}
    if name in simple:
        value = getattr(d, name)()
        assert simple[name](value), (value, x.events()[-500:])
    elif name in ("powerOff", "powerOn", "brakeRelease"):
        d.powerOff()
        assert d.robotmode() == "Robotmode: POWER_OFF" and _eventually(lambda: not x.c.isProgramRunning())
        d.powerOn()
        assert d.robotmode() == "Robotmode: IDLE"
        d.brakeRelease()
        assert d.robotmode() == "Robotmode: RUNNING"
    elif name == "stop":
        d.stop()  # raises unless the reply is exactly "Stopped"
        assert _eventually(lambda: not x.c.isProgramRunning())
    elif name == "unlockProtectiveStop":
        x.emu.trigger_protective_stop()
        assert d.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
        time.sleep(UNLOCK_S + 0.02)
        d.unlockProtectiveStop()
        assert d.safetystatus() == "Safetystatus: NORMAL"
    elif name in ("popup", "closePopup"):
        d.popup("harvest test")
        assert x.emu.state()["popup"] == "harvest test"
        d.closePopup()
        assert x.emu.state()["popup"] is None
    elif name == "closeSafetyPopup":
        d.closeSafetyPopup()
        assert "safety popup closed" in x.events("dashboard")
    elif name == "addToLog":
        d.addToLog("harvest conformance")
        assert "log: harvest conformance" in x.events("log")
    elif name == "setUserRole":  # the Python binding does not export ur_rtde::UserRole: no call converts
        with pytest.raises(TypeError):
            d.setUserRole("operator")
        assert x.emu.ask("setUserRole operator") == "Setting user role: operator"  # the line itself
        assert x.emu.state()["user_role"] == "OPERATOR"
    elif name == "restartSafety":
        x.emu.trigger_protective_stop()
        d.restartSafety()
        assert d.safetystatus() == "Safetystatus: NORMAL" and d.robotmode() == "Robotmode: POWER_OFF"
    elif name in ("send", "receive"):
        d.send("robotmode\n")
        assert d.receive().strip() == "Robotmode: RUNNING"
    elif name in ("play", "pause", "loadURP"):  # no URP programs exist here: PolyScope's replies, the client raises
        call = {"play": d.play, "pause": d.pause, "loadURP": lambda: d.loadURP("harvest.urp")}[name]
        with pytest.raises(RuntimeError):
            call()
    elif name in ("connect", "disconnect", "quit"):
        import dashboard_client

        n_open = x.emu.state()["connections"]["dashboard"]
        d2 = dashboard_client.DashboardClient(x.host)
        d2.connect()
        assert d2.isConnected() and d2.robotmode() == "Robotmode: RUNNING"
        d2.quit()  # the emulator closes the connection
        assert _eventually(lambda: x.emu.state()["connections"]["dashboard"] == n_open)
        d2.disconnect()
        assert not d2.isConnected()
    elif name == "shutdown":
        pytest.skip("run last, by test_dashboard_shutdown_stops_the_controller")


for _n in ("polyscopeVersion", "getSerialNumber", "getRobotModel", "isInRemoteControl", "robotmode", "safetymode",
           "safetystatus", "programState", "running", "getLoadedProgram", "isProgramSaved", "isConnected",
           "powerOff", "powerOn", "brakeRelease", "stop", "unlockProtectiveStop", "popup", "closePopup",
           "closeSafetyPopup", "addToLog", "setUserRole", "restartSafety", "send", "receive", "play", "pause",
           "loadURP", "shutdown"):
    DASHBOARD[_n] = _dash
_dash_connection = _once(_dash)
for _n in ("connect", "disconnect", "quit"):
    DASHBOARD[_n] = _dash_connection


@pytest.mark.parametrize("name", sorted(set(DASHBOARD) - {"shutdown"}))
def test_dashboard(x, name):
    DASHBOARD[name](x, name)


def test_dashboard_shutdown_stops_the_controller(cell):
    """The last test of the module: ``shutdown`` powers the controller off and ends the emulator.
    (The RTDE clients go first: ur_rtde 1.6.5 aborts its process when a link it holds breaks.)"""
    cell.restore()
    for obj in (cell.io, cell.c, cell.r):
        obj.disconnect()
    cell.d.shutdown()
    assert _eventually(lambda: cell.emu._proc.poll() is not None, 5.0)
