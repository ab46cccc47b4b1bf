<!--
  One differential-drive robot with a 2D lidar. scene.py attaches a copy per robot under the
  prefix "<name>/" and resizes it from the RobotSpec (wheel radius, wheel base).

  Frame: x forward, y left, z up; origin on the ground under the wheel axle.

  Wheels: hinge joints about y driven by velocity servos (with gearbox armature). A sphere
  collision geom gives one rolling contact point in the wheel plane (a cylinder only shows the
  wheel). The wheel contact is stiff (solref 0.01 = 2 timesteps, solimp 0.99) so soft-contact
  creep stays small: over an explorer episode the chassis turns 0.994x and drives 0.998x what
  ideal rolling of the measured wheel rotations gives.
  Casters: frictionless spheres fixed to the chassis (they carry load, never resist motion).
  Support is statically determinate: the wheels and the rear caster touch the floor, the
  battery puts the centre of mass just behind the axle so the wheels carry ~85 % of the weight
  (traction independent of contact softness), and the front caster floats 3 mm above the floor,
  touching only if the robot pitches forward (anti-tip).
  The lidar site sits inside the chassis at 0.17 m (its rays exclude this body), so other
  robots' lidars see this robot's 0.28 m wide chassis; the housing on top is only visual.
-->
<mujoco model="dkcf_robot">
  <compiler angle="radian" autolimits="true"/>
  <worldbody>
    <body name="base">
      <freejoint name="root"/>
      <geom name="chassis" type="cylinder" size="0.14 0.07" pos="0 0 0.115" mass="4.0"
            group="2" rgba="0.2 0.4 0.8 1"/>
      <geom name="housing" type="cylinder" size="0.05 0.02" pos="0 0 0.205" mass="0.2"
            group="2" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0"/>
      <geom name="nose" type="box" size="0.035 0.03 0.004" pos="0.095 0 0.189" mass="0.01"
            group="2" rgba="1 1 1 1" contype="0" conaffinity="0"/>
      <geom name="battery" type="box" size="0.04 0.06 0.03" pos="-0.06 0 0.08" mass="1.5"
            group="2" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <geom name="caster_back" type="sphere" size="0.02" pos="-0.11 0 0.02" mass="0.05"
            group="3" condim="1" priority="1" friction="0 0 0" rgba="0.3 0.3 0.3 1"/>
      <geom name="caster_front" type="sphere" size="0.02" pos="0.11 0 0.023" mass="0.05"
            group="3" condim="1" priority="1" friction="0 0 0" rgba="0.3 0.3 0.3 1"/>
      <site name="lidar" pos="0 0 0.17" size="0.01" group="2"/>
      <body name="wheel_left" pos="0 0.16 0.05">
        <joint name="wheel_left" type="hinge" axis="0 1 0" damping="0.001" armature="0.02"/>
        <geom name="wheel_left" type="sphere" size="0.05" mass="0.2" group="4"
              friction="1.0 0.005 0.0001" solref="0.01 1" solimp="0.99 0.999 0.0005"
              rgba="0.15 0.15 0.15 0"/>
        <geom name="wheel_left_visual" type="cylinder" size="0.05 0.015"
              quat="0.7071068 0.7071068 0 0" mass="0" contype="0" conaffinity="0" group="3"
              rgba="0.15 0.15 0.15 1"/>
      </body>
      <body name="wheel_right" pos="0 -0.16 0.05">
        <joint name="wheel_right" type="hinge" axis="0 1 0" damping="0.001" armature="0.02"/>
        <geom name="wheel_right" type="sphere" size="0.05" mass="0.2" group="4"
              friction="1.0 0.005 0.0001" solref="0.01 1" solimp="0.99 0.999 0.0005"
              rgba="0.15 0.15 0.15 0"/>
        <geom name="wheel_right_visual" type="cylinder" size="0.05 0.015"
              quat="0.7071068 0.7071068 0 0" mass="0" contype="0" conaffinity="0" group="3"
              rgba="0.15 0.15 0.15 1"/>
      </body>
    </body>
  </worldbody>
  <!-- Velocity servos without a torque clamp: with implicitfast the kv term is integrated
       implicitly, which stays stable at a 5 ms step only while the servo is linear (a clamped
       servo plus the light wheel chatters). Traction is limited by wheel friction anyway. -->
  <actuator>
    <velocity name="wheel_left" joint="wheel_left" kv="8"/>
    <velocity name="wheel_right" joint="wheel_right" kv="8"/>
  </actuator>
</mujoco>
