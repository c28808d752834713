<!--
  A rectangular wiping tool that replaces the Panda's gripper (robosuite's WipingGripper: a 12 x 5 x 3 cm
  box, 0.3 kg, mounted 1.5 cm below the hand flange and turned -90 degrees about the flange axis).

  wavejax.robot.load_model(scene, tool="wiping_tool.xml") removes the hand's gripper (fingers, finger
  actuators, hand geoms, the fingertip TCP) and attaches the body "body" below to the hand, its names
  prefixed "tool_". The TCP of a tool scene is the centre of the tool's bottom face, the surface that
  wipes: the site "tcp" here (kept as "tcp" in the scene).

  The collision geom "box" ("tool_box" in the scene) has contype = conaffinity = 0 like every Panda geom;
  the scene names its contact pair with the table.
-->
<mujoco model="wiping_tool">
  <worldbody>
    <body name="body" pos="0 0 0.015" quat="0.7071068 0 0 -0.7071068">
      <inertial pos="0 0 0" mass="0.3" diaginertia="1e-3 1e-3 1e-3"/>
      <geom name="box" type="box" size="0.06 0.025 0.015" rgba="0.25 0.25 0.25 1"
            contype="0" conaffinity="0" group="1"/>
      <site name="tcp" pos="0 0 0.015" size="0.005" rgba="1 0 0 1" group="2"/>
    </body>
  </worldbody>
</mujoco>
