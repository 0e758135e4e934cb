<!-- UR3 block push: a UR3-like 6-DoF arm with a flat pusher, a table, two blocks, two goals.
     Written for imle_gym; where each number comes from is in assets/README.md. Units: m, kg, rad. -->
<mujoco model="ur3_block_push">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="512" offheight="512"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default>
    <default class="arm">
      <joint damping="2" armature="0.05" frictionloss="0"/>
      <geom contype="0" conaffinity="0" rgba="0.7 0.72 0.75 1" group="1"/>
      <position kp="400" kv="40" forcerange="-56 56"/>
      <default class="wrist">
        <position kp="200" kv="20" forcerange="-12 12"/>
      </default>
    </default>
    <default class="block">
      <geom type="box" size="0.02 0.02 0.02" mass="0.1" friction="0.5 0.005 0.0001"
            condim="4" solref="0.004 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.8" rgb2="0.78 0.78 0.76"
             width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 0.3 1.5" dir="0 0 -1" castshadow="false"/>
    <geom name="table" type="box" pos="0 0.3 -0.02" size="0.6 0.45 0.02" material="table"
          friction="0.5 0.005 0.0001"/>
    <camera name="top" pos="0 0.3 0.75" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <!-- Opposite the arm, 45 degrees down onto the blocks' area: it sees the blocks that the
         arm hides from the top camera when the tip is over them. -->
    <camera name="angled" pos="0 0.75 0.42" xyaxes="-1 0 0 0 -0.7071068 0.7071068" fovy="50"/>
    <site name="goal_0" type="cylinder" pos="-0.08 0.42 0.0005" size="0.05 0.0005"
          rgba="0.2 0.8 0.3 0.6"/>
    <site name="goal_1" type="cylinder" pos="0.08 0.42 0.0005" size="0.05 0.0005"
          rgba="0.2 0.8 0.3 0.6"/>
    <body name="block_0" pos="-0.05 0.25 0.02">
      <freejoint name="block_0"/>
      <geom name="block_0" class="block" rgba="0.85 0.25 0.2 1"/>
    </body>
    <body name="block_1" pos="0.05 0.25 0.02">
      <freejoint name="block_1"/>
      <geom name="block_1" class="block" rgba="0.2 0.35 0.85 1"/>
    </body>
    <!-- The arm: base on the table edge, its planar direction turned toward +y. -->
    <body name="base" pos="0 -0.05 0" quat="0.7071068 0 0 0.7071068" childclass="arm">
      <geom type="cylinder" size="0.064 0.03" pos="0 0 0.03"/>
      <body name="shoulder_link" pos="0 0 0.1519" gravcomp="1">
        <inertial pos="0 0 0" mass="2.0" diaginertia="0.0081 0.0081 0.0056"/>
        <joint name="shoulder_pan" axis="0 0 1" range="-6.2832 6.2832"/>
        <geom type="cylinder" size="0.045 0.06" pos="0 0 -0.04"/>
        <body name="upper_arm_link" pos="0 0.1198 0" gravcomp="1">
          <inertial pos="0 0 0.12" mass="3.42" diaginertia="0.0217 0.0217 0.0096"/>
          <joint name="shoulder_lift" axis="0 1 0" range="-6.2832 6.2832"/>
          <geom type="capsule" size="0.038" fromto="0 0 0 0 0 0.24365"/>
          <body name="forearm_link" pos="0 -0.0925 0.24365" gravcomp="1">
            <inertial pos="0 0 0.107" mass="1.26" diaginertia="0.0065 0.0065 0.0035"/>
            <joint name="elbow" axis="0 1 0" range="-3.1416 3.1416"/>
            <geom type="capsule" size="0.03" fromto="0 0 0 0 0 0.21325"/>
            <body name="wrist_1_link" pos="0 0 0.21325" gravcomp="1">
              <inertial pos="0 0.04 0" mass="0.8" diaginertia="0.0013 0.0013 0.0012"/>
              <joint name="wrist_1" axis="0 1 0" range="-6.2832 6.2832"/>
              <geom type="cylinder" size="0.032 0.04" pos="0 0.045 0" zaxis="0 1 0"/>
              <body name="wrist_2_link" pos="0 0.08505 0" gravcomp="1">
                <inertial pos="0 0 0.04" mass="0.8" diaginertia="0.0013 0.0013 0.0012"/>
                <joint name="wrist_2" axis="0 0 1" range="-6.2832 6.2832"/>
                <geom type="cylinder" size="0.032 0.04" pos="0 0 0.045"/>
                <body name="wrist_3_link" pos="0 0 0.08535" gravcomp="1">
                  <inertial pos="0 0.06 0" mass="0.35" diaginertia="0.0003 0.0003 0.0003"/>
                  <joint name="wrist_3" axis="0 1 0" range="-6.2832 6.2832"/>
                  <geom type="cylinder" size="0.032 0.02" pos="0 0.06 0" zaxis="0 1 0"/>
                  <!-- Flat pusher: a disc-ended rod 0.1 m long on the flange (flange at y=0.0819). -->
                  <geom name="pusher" type="cylinder" size="0.012 0.05" pos="0 0.1319 0"
                        zaxis="0 1 0" contype="1" conaffinity="1" mass="0.05"
                        rgba="0.25 0.25 0.25 1" friction="0.3 0.005 0.0001"/>
                  <site name="tip" pos="0 0.1819 0" zaxis="0 1 0" size="0.005"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" class="arm" ctrlrange="-6.2832 6.2832"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="arm" ctrlrange="-6.2832 6.2832"/>
    <position name="elbow" joint="elbow" class="arm" ctrlrange="-3.1416 3.1416"/>
    <position name="wrist_1" joint="wrist_1" class="wrist" ctrlrange="-6.2832 6.2832"/>
    <position name="wrist_2" joint="wrist_2" class="wrist" ctrlrange="-6.2832 6.2832"/>
    <position name="wrist_3" joint="wrist_3" class="wrist" ctrlrange="-6.2832 6.2832"/>
  </actuator>
</mujoco>
