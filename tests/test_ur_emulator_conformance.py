"""ur_rtde 1.6.5 against the emulator, one test per row of docs/ur-rtde-conformance.md.

Every public name of RTDEControlInterface, RTDEReceiveInterface, RTDEIOInterface and
DashboardClient is a row: emulated (its effect checked with the real client against the
robot model's truth), constant (a fixed value for a quantity the emulator does not model),
client-side (never reaches the controller) or refused (the call stops the control program
with a logged reason, or the client raises / returns False, never a True without effect).
The rows are tested in ``test_ur_emulator_conformance_control_motion.py``, ``..._control_queries.py``,
``..._receive_io.py`` and ``..._dashboard.py``: one emulator process and one set of clients
(``ur_conformance.py``) serve each of those files; each row restores the program (reupload) and the
robot (home pose) that a previous row changed. This file checks that the table and the tests agree.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.network

DOC = Path(__file__).resolve().parents[1] / "docs" / "ur-rtde-conformance.md"
def _doc_rows() -> dict[tuple[str, str], dict]:
    rows_ = {}
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0].startswith("`") and cells[1] in ("control", "receive", "io", "dashboard"):
            rows_[(cells[1], cells[0].strip("`"))] = {"status": cells[2], "test": cells[3], "notes": cells[4]}
    return rows_


def test_conformance_table_covers_every_public_name_with_a_test():
    import dashboard_client
    import rtde_control
    import rtde_io
    import rtde_receive
    import test_ur_emulator_conformance_control_motion as control_motion
    import test_ur_emulator_conformance_control_queries as control_queries
    import test_ur_emulator_conformance_dashboard as dashboard
    import test_ur_emulator_conformance_receive_io as receive_io

    from harvest.ur_emulator.commands import COMMANDS

    assert not set(control_motion.CONTROL) & set(control_queries.CONTROL)
    CONTROL = {**control_motion.CONTROL, **control_queries.CONTROL}
    RECEIVE, IO, DASHBOARD = receive_io.RECEIVE, receive_io.IO, dashboard.DASHBOARD
    # the file that tests each row: the table names it before the test
    files = {(kind, name): Path(module.__file__).name
             for module, kind, table in ((control_motion, "control", control_motion.CONTROL),
                                         (control_queries, "control", control_queries.CONTROL),
                                         (receive_io, "receive", RECEIVE), (receive_io, "io", IO),
                                         (dashboard, "dashboard", DASHBOARD))
             for name in table}
    doc = _doc_rows()
    classes = {"control": (rtde_control.RTDEControlInterface, CONTROL),
               "receive": (rtde_receive.RTDEReceiveInterface, RECEIVE),
               "io": (rtde_io.RTDEIOInterface, IO), "dashboard": (dashboard_client.DashboardClient, DASHBOARD)}
    for kind, (cls, table) in classes.items():
        public = {n for n in dir(cls) if not n.startswith("_")}
        documented = {name for k, name in doc if k == kind}
        assert public == documented, (kind, sorted(public ^ documented))
        assert public == set(table), (kind, sorted(public ^ set(table)))
    for (kind, name), row in doc.items():
        assert row["status"] in ("emulated", "refused", "constant", "client-side"), (name, row)
        test_id = "test_dashboard_shutdown_stops_the_controller" if name == "shutdown" else f"test_{kind}[{name}]"
        assert test_id in row["test"], (name, row["test"])
        assert row["test"].startswith(f"{files[kind, name]}::"), (name, row["test"], files[kind, name])
        assert row["notes"], name
    # the control script commands the emulator refuses are the rows marked refused
    refused_commands = {c.name for c in COMMANDS.values() if c.handler is None}
    assert refused_commands <= {name for (k, name), row in doc.items() if k == "control" and row["status"] ==
                                "refused"}, refused_commands
    counts: dict[str, dict[str, int]] = {}
    for (kind, _name), row in doc.items():
        counts.setdefault(kind, {}).setdefault(row["status"], 0)
        counts[kind][row["status"]] += 1
    summary = {m[0]: dict(zip(("emulated", "constant", "client-side", "refused", "total"), map(int, m[1:])))
               for m in re.findall(r"\| (control|receive|io|dashboard) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \|",
                                   DOC.read_text())}
    for kind, c in counts.items():
        assert {s: n for s, n in summary[kind].items() if n and s != "total"} == c, (kind, summary[kind], c)
        assert summary[kind]["total"] == sum(c.values())
