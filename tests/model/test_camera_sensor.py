"""The camera-like sensor (tissue_model.observation.observe_camera, SheetWorld(camera=...)):
on states built to have each kind of hidden vertex (outside the field of view, under the
instrument's band, under a fold of the sheet), no hidden vertex is observed; a blind frame is
the contract's empty cloud, also through the simulator node; the camera off draws what the
nominal sensor always drew."""
from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from conftest import executable
from fixtures.adversarial_states import adversarial_states

from tissue_contract import qos, topics
from tissue_contract.codecs import decode_observation, encode_pull
from tissue_contract.grid import NUM_VERTICES, REFERENCE, ROWS, SPACING, TRIANGLES, vertex_index
from tissue_model.raster import inside_triangles
from tissue_model.observation import (CameraView, covered_vertices, observe, observe_camera,
                                      under_instrument, visible_vertices)
from tissue_model.scenarios import get_scenario, observation_rng
from tissue_sim.world import SheetWorld

EVERYWHERE = CameraView(field_of_view=(-10.0, 10.0, -10.0, 10.0))
"""A view that sees the whole workspace: only the instrument and folds hide vertices."""


def covered_reference(state: np.ndarray) -> np.ndarray:
    """The self-overlap rule by brute force, every vertex against every triangle it is not a
    corner of (the reference ``covered_vertices`` must equal): inside its bounding box and
    inside it by ``inside_triangles``, pair by pair."""
    flat = np.asarray(state, dtype=np.float64).reshape(NUM_VERTICES, 2)
    tris = flat[TRIANGLES]
    corner = (TRIANGLES[None] == np.arange(NUM_VERTICES)[:, None, None]).any(axis=2)
    box = ((tris.min(axis=1)[None] <= flat[:, None]) & (flat[:, None] <= tris.max(axis=1)[None])).all(2)
    vertex, triangle = np.nonzero(box & ~corner)
    inside = inside_triangles(tris[triangle], flat[vertex, 0], flat[vertex, 1])
    out = np.zeros(NUM_VERTICES, dtype=bool)
    out[vertex[inside]] = True
    return out


def folded_sheet() -> np.ndarray:
    """The flat sheet with its rows above y = 19.75 spacings folded back down over it (mirrored
    about that line): rows 20..29 lie over rows 10..19, half a spacing off the grid rows."""
    state = REFERENCE.astype(np.float64).copy()
    fold = 19.75 * SPACING
    state[20:, :, 1] = 2 * fold - state[20:, :, 1]
    return state.astype(np.float32)


def test_a_flat_sheet_hides_only_what_is_outside_the_field_of_view():
    view = CameraView(field_of_view=(0.2, 0.6, 0.3, 0.9))
    assert not covered_vertices(REFERENCE[None]).any()
    seen = visible_vertices(REFERENCE[None], view)[0]
    x, y = REFERENCE.reshape(-1, 2).T
    expected = (x >= 0.2) & (x <= 0.6) & (y >= 0.3) & (y <= 0.9)
    assert 0 < expected.sum() < NUM_VERTICES
    np.testing.assert_array_equal(seen, expected)


def test_a_fold_hides_the_covered_vertices_of_both_layers():
    state = folded_sheet()
    covered = covered_vertices(state[None])[0].reshape(ROWS, -1)
    np.testing.assert_array_equal(covered.ravel(), covered_reference(state))
    # The folded layer (rows 20..29, now at y from 10.5 to 19.5 spacings) lies over rows
    # 11..19 of the lower one: inner vertices of both layers are hidden, the rest seen.
    assert covered[11:19, 1:-1].all()  # lower layer under the fold
    assert covered[21:29, 1:-1].all()  # the folded layer over it
    assert not covered[:10].any()  # below the fold's reach
    # The observations never contain a covered vertex.
    for k in range(20):
        obs = observe_camera(state, np.random.default_rng(k), EVERYWHERE, None, 200, 0.0)
        assert not covered.ravel()[obs.indices].any()
        assert obs.indices.size == 200


def test_the_vectorised_overlap_rule_equals_the_reference_on_hard_states():
    rng = np.random.default_rng(3)
    states = adversarial_states(get_scenario("beyond_edge"), rng)
    pick = np.concatenate([np.arange(0, 150, 30), np.arange(150, 390, 12)])  # every kind
    fast = covered_vertices(states[pick])
    assert fast.any()  # folded and collapsed states do hide vertices
    for row, k in enumerate(pick):
        np.testing.assert_array_equal(fast[row], covered_reference(states[k]), err_msg=str(k))


def test_the_instrument_band_hides_what_lies_under_it():
    view = CameraView(field_of_view=(-10.0, 10.0, -10.0, 10.0), instrument_width=0.1,
                      arm_base=(0.5, 2.5))
    tip = np.array([0.5, 0.6])
    points = REFERENCE.reshape(1, -1, 2)
    band = under_instrument(points, tip[None], view)[0]
    x, y = points[0].T.astype(np.float64)
    # the segment is vertical from (0.5, 0.6) up: within 0.05 of x = 0.5 above it, a half disc below
    expected = ((np.abs(x - 0.5) <= 0.05) & (y >= 0.6)) | (np.hypot(x - 0.5, y - 0.6) <= 0.05)
    np.testing.assert_array_equal(band, expected)
    assert band.sum() >= 12
    assert not under_instrument(points, np.full((1, 2), np.nan), view).any()  # no instrument
    seen = visible_vertices(REFERENCE[None], view, tip[None])[0]
    np.testing.assert_array_equal(seen, ~expected)


def test_the_world_observes_no_hidden_vertex_after_pulls():
    """Through SheetWorld: the instrument follows each pull's release point; every observed
    vertex is in view, off the band and uncovered; as many as num_observed or all visible."""
    view = CameraView()
    world = SheetWorld(get_scenario("beyond_edge"), seed=4, num_observed=40, camera=view)
    hidden_kinds = {"outside": 0, "band": 0}
    for _ in range(6):
        step = world.reset()
        assert world.instrument_tip is None
        for pull in range(3):
            flat = step.state.reshape(-1, 2).astype(np.float64)
            visible = visible_vertices(step.state[None], view,
                                       None if world.instrument_tip is None
                                       else world.instrument_tip[None])[0]
            obs = step.observation
            assert visible[obs.indices].all()
            assert obs.indices.size == min(40, int(visible.sum()))
            assert np.unique(obs.indices).size == obs.indices.size
            x_min, x_max, y_min, y_max = view.field_of_view
            p = flat[obs.indices]
            assert ((p[:, 0] >= x_min) & (p[:, 0] <= x_max) & (p[:, 1] >= y_min)
                    & (p[:, 1] <= y_max)).all()
            hidden_kinds["outside"] += int((~visible).sum())
            if world.instrument_tip is not None:
                band = under_instrument(flat[None], world.instrument_tip[None], view)[0]
                assert not band[obs.indices].any()
                hidden_kinds["band"] += int(band.sum())
            grasp = flat[vertex_index(27 - 2 * pull, 15)]
            step = world.apply_pull(grasp, grasp + [0.02, 0.1])
            np.testing.assert_array_equal(world.instrument_tip, grasp + [0.02, 0.1])
    assert hidden_kinds["outside"] > 0 and hidden_kinds["band"] > 0


def test_a_blind_frame_is_the_empty_cloud():
    blind = CameraView(field_of_view=(5.0, 6.0, 5.0, 6.0))
    obs = observe_camera(REFERENCE, np.random.default_rng(0), blind)
    assert obs.indices.shape == (0,) and obs.points.shape == (0, 2)
    assert obs.indices.dtype == np.uint32 and obs.points.dtype == np.float32
    world = SheetWorld(get_scenario("paper"), seed=0, camera=blind)
    assert world.reset().observation.indices.size == 0


def test_the_camera_off_draws_what_the_nominal_sensor_drew():
    world = SheetWorld(get_scenario("paper"), seed=5)
    step = world.reset()
    again = observe(step.state, observation_rng(5, 0, 0), 40, 0.02)
    np.testing.assert_array_equal(step.observation.indices, again.indices)
    np.testing.assert_array_equal(step.observation.points, again.points)


@pytest.mark.parametrize("field, value", [("field_of_view", (0.5, 0.4, 0.0, 1.0)),
                                          ("field_of_view", (0.0, 1.0, 0.0)),
                                          ("instrument_width", -0.1),
                                          ("arm_base", (np.nan, 1.0))])
def test_a_bad_camera_is_refused(field, value):
    with pytest.raises(ValueError):
        CameraView(**{field: value})


def test_the_node_publishes_a_blind_frame_as_an_empty_cloud(start_node, client):
    start_node("tissue-sim", "--ros-args", "-p", "camera:=true",
               "-p", "camera_view:=[5.0, 6.0, 5.0, 6.0]")
    got: list[PointCloud2] = []
    sub = client.node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, got.append,
                                          qos.reliable())
    pulls = client.node.create_publisher(Path, topics.PULL_COMMAND_TOPIC, qos.reliable())
    client.spin_until(lambda: sub.get_publisher_count() and pulls.get_subscription_count(), 20,
                      "the simulator's endpoints")
    client.spin_for(0.5)
    assert client.call(Trigger, topics.RESET_SERVICE).success
    client.spin_until(lambda: got, 20, "the first observation")
    assert got[0].width == 0
    decoded = decode_observation(got[0])
    assert decoded.observation.indices.size == 0
    # After a pull too (the instrument band changes nothing when nothing is in view).
    grasp = REFERENCE.reshape(-1, 2)[vertex_index(29, 15)].astype(np.float64)
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.1], got[0].header.stamp, "tissue"))
    client.spin_until(lambda: len(got) >= 2, 20, "the observation after the pull")
    assert got[1].width == 0


@pytest.mark.graph
def test_a_bad_camera_parameter_is_one_fatal_line(tmp_path):
    proc = subprocess.run([executable("tissue-sim"), "--ros-args", "-p", "camera:=true",
                           "-p", "camera_view:=[0.9, 0.1, 0.0, 1.0]"], capture_output=True,
                          text=True, timeout=60,
                          env={**os.environ, "ROS_LOG_DIR": str(tmp_path / "log")})
    out = proc.stdout + proc.stderr
    fatal = [line for line in out.splitlines() if "FATAL" in line]
    assert proc.returncode == 1 and len(fatal) == 1 and "field of view" in fatal[0], out
    assert "Traceback" not in out
