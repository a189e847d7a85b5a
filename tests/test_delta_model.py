"""The Delta 4 model: checked-in URDF, nominal dimensions, Pinocchio vs yourdfpy, bad files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

import delta_pin
from delta_pin import ClosedChainKinematics, ModelFileError
from delta_pin.robots import DeltaGeometry, delta_urdf, load_robot

ROOT = Path(__file__).resolve().parents[1]


def test_public_api_is_sorted_and_needs_no_viewer():
    assert delta_pin.__all__ == sorted(delta_pin.__all__)
    for name in delta_pin.__all__:
        assert hasattr(delta_pin, name), name
    code = "import sys, delta_pin; sys.exit('meshcat' in sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_checked_in_urdf_equals_generator_output(tmp_path):
    checked_in = (ROOT / "urdf" / "delta4.urdf").read_text(encoding="utf-8")
    assert checked_in == delta_urdf(DeltaGeometry())
    out = tmp_path / "delta4.urdf"
    subprocess.run(
        [sys.executable, str(ROOT / "urdf" / "generate_delta4.py"), str(out)], check=True, cwd=ROOT
    )
    assert out.read_text(encoding="utf-8") == checked_in


def test_home_plate_height_matches_spec():
    kinematics = ClosedChainKinematics(load_robot("delta4"))
    kinematics.solve([0.0, 0.0, 0.0, 0.0])
    p_plate = kinematics.frame_placement("plate").translation
    np.testing.assert_allclose(p_plate * 1e3, [0.0, 0.0, -536.190], atol=1e-3)
    # docs/parameters.md's 536.190 mm from the dimensions alone: sqrt(LB^2 - (R + LA - r)^2)
    assert np.sqrt(700.0**2 - (200.0 + 300.0 - 50.0) ** 2) == pytest.approx(536.190, abs=1e-3)


def test_pinocchio_and_yourdfpy_agree_on_the_open_tree(tmp_path):
    robot = load_robot("delta4", free_flyer=False)
    path = tmp_path / "delta4.urdf"
    path.write_text(robot.urdf, encoding="utf-8")
    reference = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True)
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(7)
    link_names = [link.name for link in reference.robot.links]
    for _ in range(10):
        q = rng.uniform(-1.0, 1.0, model.nq) * 0.5
        cfg = {model.names[j]: q[model.joints[j].idx_q] for j in range(1, model.njoints)}
        reference.update_cfg(cfg)
        pin.framesForwardKinematics(model, data, q)
        for link in link_names:
            fid = model.getFrameId(link, pin.FrameType.BODY)
            np.testing.assert_allclose(
                data.oMf[fid].homogeneous, reference.get_transform(link), atol=1e-12, err_msg=link
            )


def test_loop_naming_a_missing_frame_is_a_one_line_model_file_error(tmp_path):
    xml = delta_urdf().replace('frame2="plate_joint_2"', 'frame2="plate_joint_9"')
    path = tmp_path / "broken.urdf"
    path.write_text(xml, encoding="utf-8")
    with pytest.raises(ModelFileError) as info:
        load_robot(path)
    message = str(info.value)
    assert "plate_joint_9" in message and "leg_2" in message and str(path) in message
    assert "\n" not in message


def test_missing_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="no such file"):
        load_robot(tmp_path / "nothing.urdf")
