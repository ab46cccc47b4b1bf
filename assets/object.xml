<!--
  One moving object: a mocap cylinder (kinematic: moved along its path by objects.py, never
  pushed by contacts). It does not collide (contype=conaffinity=0) so a robot that meets it is
  not shoved into a wall; the lidar still sees it (rays ignore contact flags).
  scene.py attaches a copy per object under the prefix "object_<i>/" and sets radius and height.
-->
<mujoco model="dkcf_object">
  <worldbody>
    <body name="body" mocap="true">
      <geom name="geom" type="cylinder" size="0.2 0.5" pos="0 0 0.5" group="1"
            contype="0" conaffinity="0" rgba="0.85 0.2 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
