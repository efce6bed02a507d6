<!--
  frtc's built-in scene: a 4-DOF SCARA-style table-top arm pushes a red puck into a green goal disc.
  Angles are radians (compiler angle="radian"). The goal is a mocap body (no collision); the puck
  has a free joint. Puck and goal poses are randomised per episode by frtc_data.sim.env.SimEnv.
  Shadows are off: the software renderer's shadow map costs ~40 ms per frame.
-->
<mujoco model="frtc_push">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0016666666666666668" integrator="implicitfast" cone="pyramidal"/>

  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="96" offheight="96" fovy="45"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <rgba haze="0 0 0 0"/>
  </visual>

  <default>
    <joint armature="0.01" damping="0.2"/>
    <geom contype="0" conaffinity="0" solref="0.004 1"/>
    <default class="arm_visual">
      <geom rgba="0.25 0.3 0.4 1"/>
    </default>
  </default>

  <worldbody>
    <light name="key" directional="true" pos="0 0 2" dir="0.2 0.3 -1" castshadow="false"
           diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <geom name="table" type="plane" pos="0.25 0 0" size="0.45 0.35 0.02" rgba="0.82 0.78 0.7 1"
          contype="1" conaffinity="1" friction="0.35 0.005 0.0001"/>
    <geom name="table_edge" type="box" pos="0.25 0 -0.02" size="0.45 0.35 0.019"
          rgba="0.45 0.35 0.25 1"/>
    <geom name="column" type="cylinder" pos="0 0 0.16" size="0.035 0.16" class="arm_visual"/>

    <camera name="scene" pos="0.6 -0.12 0.48" xyaxes="0.324 0.946 0 -0.749 0.257 0.611" fovy="48"/>

    <body name="link1" pos="0 0 0.33" gravcomp="1">
      <joint name="shoulder" type="hinge" axis="0 0 1" range="-2.4 2.4"/>
      <geom type="capsule" fromto="0 0 0 0.22 0 0" size="0.022" class="arm_visual" mass="0.6"/>
      <body name="link2" pos="0.22 0 0" gravcomp="1">
        <joint name="elbow" type="hinge" axis="0 0 1" range="-2.7 2.7"/>
        <geom type="capsule" fromto="0 0 0.03 0.2 0 0.03" size="0.018" class="arm_visual" mass="0.4"/>
        <body name="tool" pos="0.2 0 -0.311" gravcomp="1">
          <joint name="lift" type="slide" axis="0 0 1" range="0 0.14" damping="2"/>
          <geom type="cylinder" fromto="0 0 0.015 0 0 0.30" size="0.005" rgba="0.6 0.6 0.65 1"
                mass="0.1"/>
          <camera name="wrist" pos="-0.05 0 0.13" xyaxes="0 -1 0 0.866 0 0.5" fovy="80"/>
          <body name="paddle" pos="0 0 0" gravcomp="1">
            <joint name="wrist" type="hinge" axis="0 0 1" range="-3.1 3.1"/>
            <geom name="paddle" type="box" pos="0 0 0.0" size="0.01 0.04 0.015"
                  rgba="0.95 0.6 0.1 1" contype="2" conaffinity="1" mass="0.1"
                  friction="0.3 0.005 0.0001"/>
          </body>
        </body>
      </body>
    </body>

    <body name="puck" pos="0.3 0 0.0151">
      <freejoint name="puck"/>
      <geom name="puck" type="cylinder" size="0.025 0.015" rgba="0.85 0.1 0.1 1" mass="0.08"
            contype="1" conaffinity="1" friction="0.35 0.005 0.0001"/>
      <geom type="box" pos="0.012 0 0.0151" size="0.01 0.004 0.0005" rgba="1 1 1 1"/>
    </body>

    <body name="goal" mocap="true" pos="0.25 0.1 0.0006">
      <geom name="goal" type="cylinder" size="0.045 0.0005" rgba="0.1 0.75 0.2 1"/>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder" joint="shoulder" kp="30" dampratio="1" inheritrange="1" forcerange="-8 8"/>
    <position name="elbow" joint="elbow" kp="20" dampratio="1" inheritrange="1" forcerange="-5 5"/>
    <position name="lift" joint="lift" kp="300" dampratio="1" inheritrange="1" forcerange="-30 30"/>
    <position name="wrist" joint="wrist" kp="2" dampratio="1" inheritrange="1" forcerange="-1 1"/>
  </actuator>
</mujoco>
