<!--
  Franka Emika Panda for wavejax, written from the Panda's published data (docs/spec.md §9).

  Kinematics and inertia: MuJoCo Menagerie's Panda parameters.
  Joint dynamics: robosuite's torque-controlled Panda (damping, frictionloss, armature), which is what the
  paper ran on. Torque limits: the real robot's, 87 N·m on joints 1-4 and 12 N·m on joints 5-7.

  Collision: every geom here has contype = conaffinity = 0. A scene that needs contact names the pairs it
  wants explicitly with <contact><pair>; only the hand box and the two fingertip pads are meant for that.
  Arm links are visual only.

  This file is included by the task scenes; it is a fragment (no <mujoco> compiler or option block).
-->
<mujocoinclude>
  <default>
    <default class="panda">
      <joint axis="0 0 1" frictionloss="0.1"/>
      <geom contype="0" conaffinity="0" group="1" rgba="0.95 0.95 0.95 1"/>
      <default class="panda_collision">
        <geom group="3" rgba="0.9 0.4 0.1 0.5"/>
      </default>
      <default class="panda_finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" damping="10" frictionloss="0" armature="0.001"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda" pos="-0.56 0 0.912">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom type="cylinder" size="0.06 0.07" pos="0 0 0.07" rgba="0.3 0.3 0.3 1"/>
      <body name="link1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" range="-2.8973 2.8973" damping="0.1" armature="5.0"/>
        <geom type="capsule" size="0.06" fromto="0 0 -0.19 0 0 0"/>
        <body name="link2" quat="1 -1 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628" damping="0.1" armature="2.5"/>
          <geom type="capsule" size="0.06" fromto="0 0 0 0 -0.2 0"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" range="-2.8973 2.8973" damping="0.1" armature="1.6666667"/>
            <geom type="capsule" size="0.055" fromto="0 0 -0.12 0 0 0"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698" damping="0.1" armature="1.25"/>
              <geom type="capsule" size="0.055" fromto="0 0 0 -0.0825 0.12 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" range="-2.8973 2.8973" damping="0.1" armature="1.0"/>
                <geom type="capsule" size="0.05" fromto="0 0 -0.25 0 0 0"/>
                <body name="link6" quat="1 1 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" range="-0.0175 3.7525" damping="0.01" armature="0.8333333"/>
                  <geom type="capsule" size="0.045" fromto="0 0 0 0.088 0 0"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" range="-2.8973 2.8973" damping="0.01" armature="0.7142857"/>
                    <geom type="cylinder" size="0.045 0.04" pos="0 0 0.06" rgba="0.3 0.3 0.3 1"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <geom name="hand_box" class="panda_collision" type="box" size="0.025 0.1 0.025"
                            pos="0 0 0.03"/>
                      <geom type="box" size="0.025 0.1 0.025" pos="0 0 0.03"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.005" rgba="1 0 0 1" group="2"/>
                      <body name="left_finger" pos="0 0 0.0584">
                        <inertial pos="0 0 0" mass="0.015" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                        <joint name="finger_joint1" class="panda_finger"/>
                        <geom type="box" size="0.01 0.006 0.025" pos="0 0.01 0.025" rgba="0.2 0.2 0.2 1"/>
                        <geom name="left_pad" class="panda_collision" type="box" size="0.011 0.004 0.01"
                              pos="0 0.004 0.045"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                        <inertial pos="0 0 0" mass="0.015" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                        <joint name="finger_joint2" class="panda_finger"/>
                        <geom type="box" size="0.01 0.006 0.025" pos="0 0.01 0.025" rgba="0.2 0.2 0.2 1"/>
                        <geom name="right_pad" class="panda_collision" type="box" size="0.011 0.004 0.01"
                              pos="0 0.004 0.045"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="motor1" joint="joint1" ctrllimited="true" ctrlrange="-87 87"/>
    <motor name="motor2" joint="joint2" ctrllimited="true" ctrlrange="-87 87"/>
    <motor name="motor3" joint="joint3" ctrllimited="true" ctrlrange="-87 87"/>
    <motor name="motor4" joint="joint4" ctrllimited="true" ctrlrange="-87 87"/>
    <motor name="motor5" joint="joint5" ctrllimited="true" ctrlrange="-12 12"/>
    <motor name="motor6" joint="joint6" ctrllimited="true" ctrlrange="-12 12"/>
    <motor name="motor7" joint="joint7" ctrllimited="true" ctrlrange="-12 12"/>
    <position name="finger1" joint="finger_joint1" kp="1000" ctrlrange="0 0.04" forcerange="-20 20"/>
    <position name="finger2" joint="finger_joint2" kp="1000" ctrlrange="0 0.04" forcerange="-20 20"/>
  </actuator>
</mujocoinclude>
