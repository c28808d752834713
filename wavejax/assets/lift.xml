<!--
  Lift: pick up a cube from a table (docs/spec.md §5).

  The table top is at z = 0.8 m. Its collision surface is a plane at that height (plane-box contact is
  far cheaper in MJX than box-box); the box under it is visual. The cube's size, position and yaw are
  randomised at reset by wavejax/tasks/lift.py, which rewrites geom_size for the cube per environment.
  Contact pairs are listed explicitly: nothing else collides. The three named guard_* only keep the hand and
  the fingertip pads out of the table; `tasks.make(physics={"guard_condim": 1})` makes them frictionless,
  which removes 36 of the scene's 112 constraint rows (docs/performance.md#constraint-rows).
-->
<mujoco model="wavejax_lift">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="pyramidal" iterations="6" ls_iterations="8">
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
    <geom name="table_top" type="plane" pos="0 0 0.8" size="0.4 0.4 0.01" friction="1.0 0.005 0.0001"
          rgba="0.6 0.45 0.3 0" contype="0" conaffinity="0"/>
    <body name="cube" pos="0 0 0.822">
      <freejoint name="cube_joint"/>
      <geom name="cube" type="box" size="0.022 0.022 0.022" density="1000" friction="1.0 0.005 0.0001"
            rgba="0.8 0.1 0.1 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="cube" geom2="table_top"/>
    <pair geom1="left_pad" geom2="cube"/>
    <pair geom1="right_pad" geom2="cube"/>
    <pair name="guard_left_pad" geom1="left_pad" geom2="table_top"/>
    <pair name="guard_right_pad" geom1="right_pad" geom2="table_top"/>
    <pair name="guard_hand" geom1="hand_box" geom2="table_top"/>
  </contact>
</mujoco>
