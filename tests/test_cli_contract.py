"""The command line's contract (issue 21): each test makes one mistake a user makes and checks
the message and the exit code (0 ok, 2 bad input, 3 some frames or nodes failed, 4 arm /
camera / connection; README "Exit codes"). One test per row of the issue's table, then the
smaller points (wrapped messages, rounded reports, degrees on the command line)."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from pose3d_scenes import make_scene

from harvest.cli import EXIT_HARDWARE, EXIT_INPUT, EXIT_PARTIAL, main
from perception.dataset import DatasetWriter, NodeAnnotation

REPO = Path(__file__).resolve().parents[1]
CELLS = REPO / "configs" / "cells"
CALIBRATION = CELLS / "sim-calibration.yaml"
JOINTS = ["90", "-120", "110", "10", "90", "0"]  # the simulated cell's scan pose [deg]


def _cell(tmp_path, **changes) -> Path:
    """The simulated cell (ground-truth keypoints) with ``section.key`` values changed."""
    data = yaml.safe_load((CELLS / "sim.yaml").read_text())
    data["calibration"]["file"] = str(CALIBRATION)
    data["keypoints"]["source"] = "ground_truth"
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        data[section][key] = value
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _dataset(root: Path, frames: int = 2, extra: dict | None = None) -> Path:
    with DatasetWriter(root) as w:
        for i in range(frames):
            frame, kp, box, pts = make_scene(seed=i)
            w.add(frame, [NodeAnnotation(kp, np.full(4, 2), box, pts, "V1")], extra)
    return root


def _err(capsys) -> tuple[str, str]:
    got = capsys.readouterr()
    assert "Traceback" not in got.err + got.out
    return got.out, " ".join(got.err.split())  # (unwrapped, so that a match never depends on the width)


# ---------------------------------------------------------------------------- the table's rows
def test_drop_deg_written_in_radians_is_refused(tmp_path, capsys):
    cell = _cell(tmp_path, **{"planning.drop_deg": [2.356, -2.094, 1.92, 0.175, 1.571, 0.0]})
    assert main(["run", "--config", str(cell)]) == EXIT_INPUT
    _, err = _err(capsys)
    assert "planning.drop_deg: [2.356, -2.094, 1.92, 0.175, 1.571, 0.0] deg looks like radians" in err
    assert "in degrees that is [135.0, -120.0, 110.0, 10.0, 90.0, 0.0]" in err and "--force" in err
    from harvest.cell import load_cell_config

    assert load_cell_config(cell, force=True)[0].planning.drop_deg[0] == 2.356  # --force: the rare real case


def test_a_negative_drop_window_is_refused(tmp_path, capsys):
    assert main(["run", "--config", str(_cell(tmp_path, **{"planning.drop_window_mm": [100, -5, 50]}))]) == EXIT_INPUT
    _, err = _err(capsys)
    assert "drop_window_mm must be 3 half-sizes between 0 and 500 mm" in err and "[100.0, -5.0, 50.0]" in err


def test_a_confirm_score_at_or_below_the_min_score_is_refused(tmp_path, capsys):
    assert main(["run", "--config", str(_cell(tmp_path, **{"keypoints.confirm_below_score": 0.4}))]) == EXIT_INPUT
    _, err = _err(capsys)
    assert "keypoints.confirm_below_score (0.4) must be above keypoints.min_score (0.5)" in err


def test_a_floor_600_m_down_is_refused(tmp_path, capsys):
    assert main(["run", "--config", str(_cell(tmp_path, **{"planning.floor_z_m": -600}))]) == EXIT_INPUT
    _, err = _err(capsys)
    assert "planning.floor_z_m: -600 m looks like millimetres" in err and "in metres that is -0.6" in err


def test_a_hand_eye_translation_in_mm_is_refused_before_anything_moves(tmp_path, capsys):
    calib = yaml.safe_load(CALIBRATION.read_text())
    calib["camera_pose"]["translation_m"] = [0.0, 70.0, 30.0]  # millimetres under a metres key
    bad = tmp_path / "handeye.yaml"
    bad.write_text(yaml.safe_dump(calib))
    assert main(["run", "--config", str(_cell(tmp_path, **{"calibration.file": str(bad)}))]) == EXIT_INPUT
    _, err = _err(capsys)
    assert f"calibration file {bad}: X_T_C puts the camera 76.2 m from the flange" in err
    assert "millimetres? In metres that is [0.0, 0.07, 0.03]" in err


def test_zero_byte_weights_are_named_not_an_index_error(tmp_path, capsys):
    empty = tmp_path / "w.pt"
    empty.touch()
    assert main(["evaluate", str(empty), "--config", "light", "--data", str(tmp_path), "--out",
                 str(tmp_path / "r")]) == EXIT_INPUT
    _, err = _err(capsys)
    assert f"weights file {empty} is empty (0 bytes" in err and "harvest train" in err
    assert not (tmp_path / "r").exists()


def test_truncated_garbage_or_unsafe_weights_get_our_message(tmp_path, capsys):
    whole = (REPO / "models" / "detector_light.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(whole[: len(whole) // 3])
    (tmp_path / "junk.pt").write_bytes(b"<html>not found</html>")
    torch.save({"model": {"w": torch.zeros(1)}, "extra": Path("x")}, tmp_path / "obj.pt")  # an object, not a tensor
    expected = {"cut.pt": "is truncated or damaged (an incomplete torch archive",
                "junk.pt": "it is not a torch file (it begins with b'<htm'",
                "obj.pt": "holds Python objects besides tensors, and only plain tensors are ever loaded"}
    for name, text in expected.items():
        assert main(["evaluate", str(tmp_path / name), "--config", "light", "--data", str(tmp_path), "--out",
                     str(tmp_path / "r")]) == EXIT_INPUT
        _, err = _err(capsys)
        assert f"weights file {tmp_path / name}" in err and text in err, err
        assert "weights_only" not in err and "trust" not in err  # torch's advice is never passed on


def test_zero_byte_checkpoint_says_what_is_wrong(tmp_path, capsys):
    data = _dataset(tmp_path / "ds", frames=1)
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").touch()
    assert main(["train", "light", "--data", str(data), "--out", str(run), "--iterations", "1",
                 "--no-progress"]) == EXIT_INPUT
    _, err = _err(capsys)
    assert f"checkpoint {run / 'checkpoint.pt'} is empty (0 bytes" in err
    assert "delete it, or pass --no-resume to start over" in err and "()" not in err


@pytest.mark.network
def test_demo_on_a_busy_emulator_address_says_so(tmp_path, capsys):
    host = f"127.{os.getpid() % 200 + 20}.91.7"
    cell = _cell(tmp_path, **{"arm.kind": "ur_rtde", "arm.host": host, "arm.start_emulator": True})
    with socket.socket() as busy:
        busy.bind((host, 29999))
        busy.listen(1)
        code = main(["demo", "--config", str(cell), "--keypoints", "ground_truth", "--nodes", "1", "--out",
                     str(tmp_path / "demo")])
    assert code == EXIT_HARDWARE
    _, err = _err(capsys)
    assert f"the emulator cannot start on {host}: port 29999 is already in use there" in err
    assert "use another 127.x.y.z address (arm.host" in err
    assert not (tmp_path / "demo").exists()  # nothing half-finished left behind


def _break_depth(root: Path, index: int, data: bytes | None = None) -> Path:
    path = root / "depth" / f"{index:06d}.png"
    if data is None:
        cv2.imwrite(str(path), np.zeros((10, 10), np.uint16))  # readable, but not the colour image's size
    else:
        path.write_bytes(data)
    return path


def test_dry_run_where_every_frame_fails_exits_3_and_labels_bad_frames(tmp_path, capsys):
    root = _dataset(tmp_path / "ds")
    _break_depth(root, 0)
    (root / "color" / "000001.png").write_bytes(b"not a png")
    code = main(["dry-run", str(root), "--calibration", str(CALIBRATION), "--keypoints", "annotations",
                 "--joints-deg", *JOINTS, "--no-pictures", "--out", str(tmp_path / "dry")])
    assert code == EXIT_PARTIAL
    out, _ = _err(capsys)
    assert "2 of 2 frames failed" in out
    doc = json.loads((tmp_path / "dry" / "report.json").read_text())
    assert [c["outcome"] for c in doc["cycles"]] == ["bad_input", "bad_input"]
    assert "differ in size" in doc["cycles"][0]["error"] and "color/000000.png" in doc["cycles"][0]["error"]
    assert "cannot read colour image" in doc["cycles"][1]["error"]


def test_dry_run_without_joints_says_pass_joints_deg_once_up_front(tmp_path, capsys):
    root = _dataset(tmp_path / "ds", frames=3)
    code = main(["dry-run", str(root), "--calibration", str(CALIBRATION), "--keypoints", "annotations",
                 "--no-pictures", "--out", str(tmp_path / "dry")])
    assert code == EXIT_INPUT
    out, err = _err(capsys)
    assert "none of the 3 frames" in err and err.count("pass --joints-deg") == 1 and "--joints-deg" not in out
    assert not (tmp_path / "dry").exists()


def test_pose3d_goes_past_a_bad_depth_file_and_names_it(tmp_path, capsys):
    root = _dataset(tmp_path / "ds")
    _break_depth(root, 1, b"garbage")
    out_json = tmp_path / "poses.json"
    assert main(["pose3d", str(root), "--json", str(out_json)]) == EXIT_PARTIAL
    out, _ = _err(capsys)
    assert "1 of 2 nodes failed" in out and "cannot read depth image" in out and "depth/000001.png" in out
    doc = json.loads(out_json.read_text())
    assert [n["ok"] for n in doc["nodes"]] == [True, False]


def test_evaluate_goes_past_an_unreadable_image_and_names_it(tmp_path, capsys):
    root = _dataset(tmp_path / "ds")
    (root / "color" / "000000.png").write_bytes(b"")
    assert main(["evaluate", str(REPO / "models" / "detector_light.pt"), "--data", str(root), "--out",
                 str(tmp_path / "r"), "--no-angles", "--no-flip", "--no-progress"]) == EXIT_PARTIAL
    out, _ = _err(capsys)
    assert "1 of 2 images failed" in out and "cannot read colour image" in out and "color/000000.png" in out
    assert json.loads((tmp_path / "r" / "report.json").read_text())["overall"]["n_images"] == 1


def test_train_on_an_empty_dataset_leaves_no_run_folder(tmp_path, capsys):
    root = tmp_path / "empty"
    with DatasetWriter(root) as w:
        w.add(make_scene()[0])  # one frame, no labelled node
    run = tmp_path / "run"
    assert main(["train", "light", "--data", str(root), "--out", str(run), "--no-progress"]) == EXIT_INPUT
    _, err = _err(capsys)
    assert "has no image with a labelled peduncle-node keypoint" in err
    assert not run.exists()


def test_demo_into_an_existing_folder_is_refused_and_overwrite_replaces_it_whole(tmp_path, capsys):
    earlier = tmp_path / "demo"
    (earlier / "captures").mkdir(parents=True)
    (earlier / "cycles.jsonl").write_text('{"kind": "run_start"}\n')
    assert main(["demo", "--config", str(_cell(tmp_path)), "--out", str(earlier)]) == EXIT_INPUT
    _, err = _err(capsys)
    assert f"--out {earlier} exists and is not empty" in err and "--overwrite to replace it whole" in err
    assert (earlier / "cycles.jsonl").read_text() == '{"kind": "run_start"}\n'  # untouched
    from harvest.commands.common import OutputFolder

    with pytest.raises(RuntimeError):  # a run that fails before producing anything puts the earlier one back
        with OutputFolder(earlier, True, ("cycles.jsonl",), "harvest demo"):
            raise RuntimeError("no cell")
    assert (earlier / "cycles.jsonl").exists() and (earlier / "captures").is_dir()
    folder = OutputFolder(earlier, True, ("cycles.jsonl",), "harvest demo")
    with folder as out:
        (out / "cycles.jsonl").write_text("new\n")
        folder.keep()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith((".demo", "demo"))) == ["demo"]
    assert [p.name for p in earlier.iterdir()] == ["cycles.jsonl"] and (earlier / "cycles.jsonl").read_text() == "new\n"


# ---------------------------------------------------------------------------- and the rest
def test_long_messages_are_wrapped_not_cut(capsys):
    from harvest.cli import wrap
    from harvest.commands.run import Progress

    text = "no collision-free approach " + "x " * 120 + "ADVICE: allow a longer cut distance"
    Progress()(0, -1, "node 3", "collision", text)
    out = capsys.readouterr().out
    assert "ADVICE: allow a longer cut distance" in out and max(len(line) for line in out.splitlines()) <= 160
    assert wrap("error: " + "word " * 40, 60).count("\n") >= 3


def test_reports_round_numbers_to_what_they_mean():
    from harvest.report import _cell

    margins = {"along_peduncle_mm": 11.244242214891152, "angle_deg": 61.21858298508348, "mean_plan_ms": 40.93}
    assert _cell(margins) == "along_peduncle_mm: 11.2, angle_deg: 61.2, mean_plan_ms: 41"


def test_joint_arguments_are_degrees_and_radians_are_refused(tmp_path, capsys):
    assert main(["ur-emulator", "--host", "127.0.0.1", "--q0", "0", "-1.57", "1.57", "-1.57", "-1.57", "0"]) == 2
    _, err = _err(capsys)
    assert "--q0: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0] deg looks like radians" in err and "--force" in err
    assert main(["plan", "--synthetic", "1", "--start", "1.57", "-2.09", "1.92", "0.17", "1.57", "0", "--out",
                 str(tmp_path / "p")]) == 2
    assert "--start: " in _err(capsys)[1] and not (tmp_path / "p").exists()
