<!--
  Wipe: wipe a dirty table (docs/spec.md §5).

  Layout as robosuite's Wipe relative to the robot: a 0.5 x 0.8 m table top whose centre is 0.56 m in front
  of the robot base (robosuite: table at x = 0.15, base at x = -0.16 - 0.5/2), top at z = 0.9 m, 12 mm below
  the base flange. The arm is panda.xml; load this scene with
  wavejax.robot.load_model("wipe.xml", tool="wiping_tool.xml"), which swaps the gripper for the wiping tool.

  The 100 blobs of dirt are task state, not geoms (wavejax/tasks/wipe.py): 100 more collision pairs would cut
  MJX's speed several times over. wipe.render_model adds visual blobs to a copy for pictures.

  One contact pair: the tool's box against the table plane, condim 4 so that the sampled torsional friction
  acts. MJX uses the pair's own friction (pair_friction) for an explicit pair, and wipe.py samples that per
  episode; the value written here is robosuite's default, overwritten at every reset.
-->
<mujoco model="wavejax_wipe">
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
    <body name="table" pos="0 0 0.875">
      <geom name="table_visual" type="box" size="0.25 0.4 0.025" rgba="0.9 0.9 0.9 1"
            contype="0" conaffinity="0"/>
    </body>
    <geom name="table_top" type="plane" pos="0 0 0.9" size="0.25 0.4 0.01" friction="0.03 0.005 0.0001"
          rgba="0.9 0.9 0.9 0" contype="0" conaffinity="0"/>
  </worldbody>

  <contact>
    <pair name="tool_table" geom1="tool_box" geom2="table_top" condim="4" friction="0.03 0.03 0.005 0.0001 0.0001"/>
  </contact>
</mujoco>
