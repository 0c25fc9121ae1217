<!--
  Franka Emika Panda, written in this repository from the vendor's modified Denavit-Hartenberg parameters
  (Craig convention: T_{i-1,i} = RotX(alpha) TransX(a) RotZ(q_i) TransZ(d)); each body below is placed at
  pos = (a, -d sin(alpha), d cos(alpha)) with quat = RotX(alpha), and its hinge turns about its local z axis.
  Collision geometry: the conservative capsules of public Panda collision models (larger than the real links).
  Masses are plausible identified link masses; inertias follow from the capsules at those masses.
  Actuation: per joint, a position servo (kp) plus a velocity servo (kv) so that a joint trajectory with its
  velocity feed-forward is tracked without lag; gravity compensation on the links; torque limits per the data
  sheet via actuatorfrcrange. Joint velocity limits are stored in the custom numeric `panda/max_velocity`.
  Collision bits (shared by the whole project): robot contype 1 / conaffinity 6, objects 2 / 7, static scene 4 / 3,
  so robot-robot and static-static pairs are never tested.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>

  <custom>
    <numeric name="max_velocity" data="2.175 2.175 2.175 2.175 2.61 2.61 2.61"/>
    <numeric name="home" data="0 -0.7853981633974483 0 -1.5707963267948966 0 0.7853981633974483 0.7853981633974483"/>
  </custom>

  <default>
    <default class="panda">
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="1" frictionloss="0"/>
      <geom type="capsule" contype="1" conaffinity="6" group="3" rgba="0.95 0.95 0.95 1" condim="3"/>
      <default class="big">
        <joint actuatorfrcrange="-87 87"/>
      </default>
      <default class="small">
        <joint actuatorfrcrange="-12 12"/>
      </default>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" mass="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <geom name="link0_c0" size="0.09" fromto="-0.09 0 0.06 -0.06 0 0.06" mass="2.92" rgba="0.95 0.95 0.95 1"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <joint name="joint1" class="big" range="-2.8973 2.8973"/>
        <geom name="link1_c0" size="0.09" fromto="0 0 -0.333 0 0 -0.05" mass="4.97"/>
        <body name="link2" quat="0.7071067811865476 -0.7071067811865476 0 0" gravcomp="1">
          <joint name="joint2" class="big" range="-1.7628 1.7628"/>
          <geom name="link2_c0" size="0.09" fromto="0 0 -0.06 0 0 0.06" mass="0.646"/>
          <body name="link3" pos="0 -0.316 0" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
            <joint name="joint3" class="big" range="-2.8973 2.8973"/>
            <geom name="link3_c0" size="0.09" fromto="0 0 -0.22 0 0 -0.07" mass="3.228"/>
            <body name="link4" pos="0.0825 0 0" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
              <joint name="joint4" class="big" range="-3.0718 -0.0698"/>
              <geom name="link4_c0" size="0.09" fromto="0 0 -0.06 0 0 0.06" mass="3.587"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.7071067811865476 -0.7071067811865476 0 0" gravcomp="1">
                <joint name="joint5" class="small" range="-2.8973 2.8973"/>
                <geom name="link5_c0" size="0.09" fromto="0 0 -0.31 0 0 -0.21" mass="1.0"/>
                <geom name="link5_c1" size="0.055" fromto="0 0.08 -0.20 0 0.08 -0.06" mass="0.225"/>
                <body name="link6" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
                  <joint name="joint6" class="small" range="-0.0175 3.7525"/>
                  <geom name="link6_c0" size="0.08" fromto="0 0 -0.07 0 0 0.01" mass="1.666"/>
                  <body name="link7" pos="0.088 0 0" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
                    <joint name="joint7" class="small" range="-2.8973 2.8973"/>
                    <geom name="link7_c0" size="0.07" fromto="0 0 -0.06 0 0 0.08" mass="0.635"/>
                    <geom name="link7_c1" size="0.045" fromto="0.0435 0.0435 0.09 0.0365 0.0365 0.09" mass="0.1"/>
                    <body name="flange" pos="0 0 0.107" gravcomp="1">
                      <site name="flange" size="0.005" rgba="1 0 0 1" group="4"/>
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
    <position name="pos1" joint="joint1" kp="4500" ctrlrange="-2.8973 2.8973"/>
    <position name="pos2" joint="joint2" kp="4500" ctrlrange="-1.7628 1.7628"/>
    <position name="pos3" joint="joint3" kp="4500" ctrlrange="-2.8973 2.8973"/>
    <position name="pos4" joint="joint4" kp="4500" ctrlrange="-3.0718 -0.0698"/>
    <position name="pos5" joint="joint5" kp="2000" ctrlrange="-2.8973 2.8973"/>
    <position name="pos6" joint="joint6" kp="2000" ctrlrange="-0.0175 3.7525"/>
    <position name="pos7" joint="joint7" kp="2000" ctrlrange="-2.8973 2.8973"/>
    <velocity name="vel1" joint="joint1" kv="150" ctrlrange="-2.175 2.175"/>
    <velocity name="vel2" joint="joint2" kv="150" ctrlrange="-2.175 2.175"/>
    <velocity name="vel3" joint="joint3" kv="150" ctrlrange="-2.175 2.175"/>
    <velocity name="vel4" joint="joint4" kv="150" ctrlrange="-2.175 2.175"/>
    <velocity name="vel5" joint="joint5" kv="40" ctrlrange="-2.61 2.61"/>
    <velocity name="vel6" joint="joint6" kv="40" ctrlrange="-2.61 2.61"/>
    <velocity name="vel7" joint="joint7" kv="40" ctrlrange="-2.61 2.61"/>
  </actuator>
</mujoco>
