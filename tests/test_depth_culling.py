"""The depth renderer's culling on a scene built for it: every pixel equals MuJoCo's
ray casting of every ray, and the rays it casts stay near what is really hit."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import cast_every_ray

from dribblelab.sim.raycast_depth import (
  DepthCamera,
  RaycastDepthRenderer,
  cone_block,
  cull_shapes,
  pixel_rays,
)

# A camera 1 m up looking 20 degrees down (the sky above the horizon) at: a sphere, a tilted capsule, a cylinder
# lying across the view, a box that reaches from behind the camera to in front of
# it (beside and below it, as the T1's trunk is), a sphere across the camera's plane
# at the image's edge (as the T1's hands are), and a box wholly behind it.
SCENE = """
<mujoco>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1"/>
    <camera name="eye" pos="0 0 1" xyaxes="0 -1 0 0.342 0 0.940" fovy="60"/>
    <geom name="ball" type="sphere" size="0.11" pos="1.5 0.2 0.11"/>
    <geom name="post" type="capsule" size="0.22 0.6" pos="3 -0.8 0.8" euler="25 10 0"/>
    <geom name="log" type="cylinder" size="0.08 0.5" pos="2 0.6 0.1" euler="90 0 40"/>
    <geom name="trunk" type="box" size="0.3 0.15 0.2" pos="0 0 0.55"/>
    <geom name="hand" type="sphere" size="0.1" pos="0.03 0.17 0.9"/>
    <geom name="behind" type="box" size="0.2 0.2 0.2" pos="-1.5 0 1"/>
  </worldbody>
</mujoco>
"""
HEIGHT, WIDTH = 108, 192


@pytest.fixture(scope="module")
def scene():
  model = mujoco.MjModel.from_xml_string(SCENE)
  cam = DepthCamera(cam_id=0, height=HEIGHT, width=WIDTH, geom_groups=(0,))
  renderer = RaycastDepthRenderer(model, [cam], num_envs=3, threads=2)
  # Three envs of the one state, split between the two threads.
  data = mujoco.MjData(model)
  qpos = np.zeros((3, model.nq))
  mocap = np.zeros((3, 0, 3)), np.zeros((3, 0, 4))
  yield model, renderer, data, qpos, mocap
  renderer.close()


def _full_casting(model, data, renderer) -> tuple[np.ndarray, np.ndarray]:
  """Every ray through MuJoCo's ray casting: planar depth [H*W], 0 = miss."""
  mujoco.mj_kinematics(model, data)
  mujoco.mj_camlight(model, data)
  return cast_every_ray(model, data, 0, renderer._rays[0])


def test_culled_frames_equal_casting_every_ray(scene):
  model, renderer, data, qpos, mocap = scene
  renderer.render(qpos, *mocap)
  frames = renderer.depth[0][..., 0].reshape(3, -1).numpy()
  full, geom = _full_casting(model, data, renderer)
  names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in geom}
  # Every kind of geom is in view, the ground and the sky too.
  assert {"ground", "ball", "post", "log", "trunk", "hand"} <= names
  assert (geom < 0).any()
  for frame in frames:
    np.testing.assert_allclose(frame, full, atol=1e-5, rtol=0)


def test_the_rays_cast_stay_near_what_is_hit(scene):
  model, renderer, data, qpos, _ = scene
  mujoco.mj_kinematics(model, data)
  mujoco.mj_camlight(model, data)
  pose = {
    name: getattr(data, name).copy()
    for name in ("cam_xpos", "cam_xmat", "geom_xpos", "geom_xmat")
  }
  origin, rotation = renderer._camera_pose(pose, renderer._cameras[0])
  near = renderer._near_geoms(
    renderer._cameras[0], [pose], origin[None], rotation[None], renderer._rays[0][2]
  )[0]
  _, geom = _full_casting(model, data, renderer)
  hit_other = geom > 0  # geom 0 is the ground
  assert np.all(near[hit_other])  # never a pixel missed
  # It casts at most 2.5 times the rays that hit something other than the ground
  # (2.04 here; in frames of evaluation trials, culling by bounding spheres cast
  # 3.8 times as many, a third of them for the T1's trunk, which none hit), and
  # none for the box behind the camera alone.
  assert near.sum() < 2.5 * hit_other.sum()
  behind = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "behind")]
  key = renderer._rays[0][2].tobytes()
  renderer._bounded[key], renderer._shapes[key] = (
    np.array(behind),
    cull_shapes(model, behind),
  )
  alone = renderer._near_geoms(
    renderer._cameras[0], [pose], origin[None], rotation[None], renderer._rays[0][2]
  )
  assert not alone.any()
  del renderer._bounded[key]  # the fixture's renderer culls by every geom again


def test_a_strided_camera_casts_one_ray_per_block_and_fills_the_block():
  """At stride 2 the frame is the 54 x 96 camera's image (the same field of view),
  each pixel repeated over its 2 x 2 block: culled as at full resolution, the cone
  test on 2 x 2 blocks of the cast image (54 rows do not divide by 4)."""
  model = mujoco.MjModel.from_xml_string(SCENE)
  cam = DepthCamera(cam_id=0, height=HEIGHT, width=WIDTH, geom_groups=(0,), stride=2)
  assert cone_block(HEIGHT // 2, WIDTH // 2) == 2
  renderer = RaycastDepthRenderer(model, [cam], num_envs=3, threads=2)
  try:
    renderer.render(np.zeros((3, model.nq)), np.zeros((3, 0, 3)), np.zeros((3, 0, 4)))
    frames = renderer.depth[0][..., 0].numpy().copy()
  finally:
    renderer.close()
  assert frames.shape == (3, HEIGHT, WIDTH)
  data = mujoco.MjData(model)
  mujoco.mj_kinematics(model, data)
  mujoco.mj_camlight(model, data)
  groups = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
  groups[0] = 1
  unit, planar = pixel_rays(HEIGHT // 2, WIDTH // 2, float(model.cam_fovy[0]))
  coarse, geom = cast_every_ray(model, data, 0, (unit, planar, groups))
  names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in geom}
  assert {"ground", "ball", "post", "log", "trunk", "hand"} <= names
  expected = coarse.reshape(HEIGHT // 2, WIDTH // 2).repeat(2, axis=0).repeat(2, axis=1)
  for frame in frames:
    np.testing.assert_allclose(frame, expected, atol=1e-5, rtol=0)


def test_a_stride_that_does_not_divide_the_image_is_refused():
  model = mujoco.MjModel.from_xml_string(SCENE)
  cam = DepthCamera(cam_id=0, height=HEIGHT, width=WIDTH, geom_groups=(0,), stride=5)
  with pytest.raises(ValueError, match="stride of 5 does not divide"):
    RaycastDepthRenderer(model, [cam], num_envs=1, threads=1)
