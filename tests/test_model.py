"""The URDF and its engine-free spec: faithful to the original robot, and strict about bad files."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from biped_bench.model.spec import DEFAULT_URDF, SpecError, load_spec


def test_spec_reads_the_original_robot():
    spec = load_spec()
    # ORIGINAL-ROBOT.md: masses, segment lengths, limits.
    masses = {n: spec.links[n].mass_kg for n in ("waist", "thighR", "thighL", "shankR", "shankL", "footR", "footL")}
    assert masses == {"waist": 0.36416, "thighR": 0.045155, "thighL": 0.045155, "shankR": 0.069508,
                      "shankL": 0.069508, "footR": 0.0098175, "footL": 0.0098175}
    assert spec.dof_joints == ("outer_ring_inner_ring", "boom_waist", "waist_thighR", "waist_thighL",
                               "thighR_shankR", "thighL_shankL")
    assert spec.foot_links == ("footR", "footL")
    assert spec.standing_height_m == pytest.approx(0.385)  # 0.190 + 0.175 + 0.02
    assert spec.waist_origin_m == (0.0, 0.41)
    np.testing.assert_allclose(spec.lower_limits, [-0.8, -0.8, -0.0012, -0.0012])
    np.testing.assert_allclose(spec.upper_limits, [0.8, 0.8, 1.4, 1.4])
    assert spec.joints["waist_thighR"].origin_m[1] == pytest.approx(-0.0775)  # right = -y
    assert spec.robot_mass_kg == pytest.approx(0.36416 + 2 * (0.045155 + 0.069508 + 0.0098175))


def test_import_loads_no_engine():
    code = ("import sys, gymnasium as gym, biped_bench; "
            "print(sorted(m for m in ('pybullet', 'mujoco', 'dartpy', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_missing_urdf_names_the_file(tmp_path):
    missing = tmp_path / "nope.urdf"
    with pytest.raises(SpecError, match="nope.urdf.*not found"):
        load_spec(missing)


def test_malformed_urdf_names_the_file(tmp_path):
    broken = tmp_path / "broken.urdf"
    broken.write_text(DEFAULT_URDF.read_text()[:500])
    with pytest.raises(SpecError, match="broken.urdf.*not valid XML"):
        load_spec(broken)


def test_urdf_with_a_bad_number_names_file_link_and_value(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text(DEFAULT_URDF.read_text().replace('<mass value="0.36416"/>', '<mass value="heavy"/>'))
    with pytest.raises(SpecError, match=r"bad.urdf: link 'waist'.*'heavy'"):
        load_spec(bad)


def test_urdf_that_is_not_a_walker(tmp_path):
    other = tmp_path / "other.urdf"
    other.write_text('<robot name="x"><link name="a"/></robot>')
    with pytest.raises(SpecError, match="other.urdf: expected one prismatic joint along x"):
        load_spec(other)
