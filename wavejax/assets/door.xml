<!--
  Door: open a spring-latched door (docs/spec.md §5).

  The door assembly hangs from one fixed body, door_frame, whose position and yaw tasks/door.py rewrites per
  episode (body_pos, body_quat). In the frame's coordinates the door faces the robot (-x), the hinge is on
  the +y side and the free edge on the -y side; the frame origin is on the table top at the door's closed
  centre line.

  The door (hinge about -z, so a positive angle swings the free edge towards the robot, range 0 to 0.4 rad,
  damping 0.1, no friction) carries a lever handle on the latch joint (axis -x: a positive angle pushes the
  lever down; range +-1.57 rad, spring 1 N·m/rad towards 0, 0.1 N·m of dry friction). The latch body is
  balanced (its centre of mass on the axis), so gravity does not turn it. MuJoCo's dry friction is a soft
  constraint that creeps under a held torque below the friction level; solimpfriction 0.99 keeps that
  creep to a few mrad per second.

  The mechanism that keeps the door shut: a tongue on the latch, in the door's plane, reaches past the free
  edge behind a stop on the frame. Pulled while the tongue is level, the tongue meets the stop after 2 mm and
  the door stays shut. The tongue clears the stop only when it is turned about 73 degrees either way (the
  stop is 16 cm tall, 3 cm from the latch axis); the spring then turns it back once released. That contact is
  one frictionless pair (condim 1).

  Contact pairs are listed explicitly: the tongue against the stop, and the two fingertip pads against the
  handle's end, which the fingertips hold by its shape, not by friction: a paddle on the lever's end that the
  closed fingertips push round from above (its face turns with the lever, so the push always meets it
  square, and the gripper keeps pointing down), and a flange at the paddle's front edge that the fingertips
  hook behind to pull the door open (4 pairs, box against box). Nothing else collides (the scripted operator
  never touches the door panel with the arm or the gripper). impratio 10 is left from an earlier, friction-held
  grip; the mechanism tests were measured with it.
-->
<mujoco model="wavejax_door">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="pyramidal" impratio="10" iterations="6" ls_iterations="8">
    <flag eulerdamp="enable"/>
  </option>
  <size memory="2M"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <include file="panda.xml"/>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.8 0.8 0.8 1" contype="0" conaffinity="0"/>
    <body name="table" pos="0 0 0.775">
      <geom name="table_visual" type="box" size="0.4 0.4 0.025" rgba="0.6 0.45 0.3 1"
            contype="0" conaffinity="0"/>
    </body>

    <body name="door_frame" pos="0.1 0 0.8">
      <geom name="post_hinge" type="box" size="0.02 0.01 0.27" pos="0 0.21 0.27" rgba="0.4 0.3 0.2 1"
            contype="0" conaffinity="0"/>
      <geom name="post_latch" type="box" size="0.02 0.01 0.27" pos="0 -0.28 0.27" rgba="0.4 0.3 0.2 1"
            contype="0" conaffinity="0"/>
      <geom name="lintel" type="box" size="0.02 0.255 0.01" pos="0 -0.035 0.55" rgba="0.4 0.3 0.2 1"
            contype="0" conaffinity="0"/>
      <!-- The strike: y from -0.27 to -0.20, x from -0.017 to 0.003, 8 cm above and below the latch axis. -->
      <geom name="latch_stop" type="box" size="0.01 0.035 0.08" pos="-0.007 -0.235 0.2" rgba="0.3 0.3 0.3 1"
            contype="0" conaffinity="0"/>

      <body name="door" pos="0 0.2 0">
        <joint name="hinge" type="hinge" axis="0 0 -1" range="0 0.4" damping="0.1"/>
        <inertial pos="0 -0.2 0.27" mass="2.5" diaginertia="0.0822 0.0524 0.0304"/>
        <geom name="panel" type="box" size="0.02 0.19 0.25" pos="0 -0.2 0.27" rgba="0.75 0.6 0.4 1"
              contype="0" conaffinity="0"/>
        <!-- door_pos of the observation: the panel's centre line at the latch's height. -->
        <site name="door" pos="0 -0.2 0.2" size="0.01" rgba="0 0 1 1" group="2"/>

        <body name="latch" pos="-0.08 -0.37 0.2">
          <joint name="latch" type="hinge" axis="-1 0 0" range="-1.57 1.57" stiffness="1" springref="0"
                 frictionloss="0.1" solimpfriction="0.99 0.99 0.001"/>
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.01 0.002 0.01"/>
          <geom name="spindle" type="cylinder" fromto="0 0 0 0.09 0 0" size="0.008" rgba="0.3 0.3 0.3 1"
                contype="0" conaffinity="0"/>
          <geom name="lever" type="capsule" fromto="0 0 0 0 0.14 0" size="0.012" rgba="0.7 0.7 0.75 1"
                contype="0" conaffinity="0"/>
          <!-- The handle's end: a paddle on the lever's end that the closed fingertips push round from above (its
               face turns with the lever, so the push always meets it square), and a flange at the paddle's
               front edge that the fingertips hook behind to pull the door. -->
          <geom name="paddle" type="box" pos="-0.04 0.12 0" size="0.03 0.025 0.006" rgba="0.7 0.7 0.75 1"
                contype="0" conaffinity="0"/>
          <geom name="flange" type="box" pos="-0.073 0.12 0.015" size="0.003 0.025 0.021"
                rgba="0.6 0.6 0.65 1" contype="0" conaffinity="0"/>
          <geom name="tongue" type="capsule" fromto="0.09 0 0 0.09 -0.085 0" size="0.005"
                rgba="0.7 0.7 0.75 1" contype="0" conaffinity="0"/>
          <!-- handle_pos of the observation: the middle of the paddle, 12 cm from the axis. -->
          <site name="handle" pos="-0.04 0.12 0" size="0.01" rgba="1 0 0 1" group="2"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair geom1="tongue" geom2="latch_stop" condim="1"/>
    <pair geom1="left_pad" geom2="paddle"/>
    <pair geom1="right_pad" geom2="paddle"/>
    <pair geom1="left_pad" geom2="flange"/>
    <pair geom1="right_pad" geom2="flange"/>
  </contact>
</mujoco>
