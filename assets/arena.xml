<!--
  dkcf-env arena: the parts of the world that do not depend on the scenario.
  scene.py adds the floor size, walls, static obstacles, robots (robot.xml) and objects
  (object.xml) with mujoco.MjSpec, and the top-down camera sized to the arena.

  Geom groups (the lidar's ray mask depends on them):
    0  static structure (walls, obstacles)          rendered, seen by the lidar
    1  moving objects (mocap cylinders)             rendered, seen by the lidar
    2  robot chassis and lidar housing              rendered, seen by other robots' lidar
    3  floor, wheel visuals, casters                rendered by render.py, never seen by a lidar
    4  wheel collision spheres                      not rendered, never seen by a lidar
-->
<mujoco model="dkcf_arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="pyramidal" solver="Newton"
          iterations="20" ls_iterations="10" tolerance="1e-8">
    <flag energy="disable"/>
  </option>
  <visual>
    <global offwidth="1280" offheight="1280"/>
    <quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.86 0.86 0.86" rgb2="0.80 0.80 0.80"/>
    <material name="floor" texture="grid" texrepeat="10 10" texuniform="true" reflectance="0"/>
    <material name="wall" rgba="0.35 0.35 0.40 1"/>
    <material name="obstacle" rgba="0.55 0.45 0.35 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 10" dir="0 0 -1" directional="true" castshadow="false"
           diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <geom name="floor" type="plane" size="5 5 0.1" material="floor" group="3"
          friction="1 0.005 0.0001"/>
  </worldbody>
</mujoco>
