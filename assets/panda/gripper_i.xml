<!--
  I-shape suction gripper (straight): the cup is on the flange axis. Dimensions from the original work's model:
  body cylinder 76 mm diameter from the flange to 0.103 m, head 10 mm diameter from 0.091 to 0.121 m, cup (tip)
  20 mm diameter ending 0.134 m from the flange. The site `tcp` sits at the cup centre; its z axis is the
  suction axis (pointing out of the cup). The geom `cup` is the suction contact surface.
-->
<mujoco model="gripper_i">
  <worldbody>
    <body name="base" gravcomp="1">
      <geom name="body" type="cylinder" size="0.038 0.0515" pos="0 0 0.0515" mass="0.6"
            contype="1" conaffinity="6" group="3" rgba="0.3 0.3 0.35 1"/>
      <geom name="head" type="cylinder" size="0.005 0.015" pos="0 0 0.106" mass="0.02"
            contype="1" conaffinity="6" group="3" rgba="0.3 0.3 0.35 1"/>
      <geom name="cup" type="cylinder" size="0.01 0.0065" pos="0 0 0.1275" mass="0.01"
            contype="1" conaffinity="6" group="3" rgba="0.1 0.6 0.9 1" condim="3"/>
      <site name="tcp" pos="0 0 0.134" size="0.004" rgba="1 0 0 1" group="4"/>
    </body>
  </worldbody>
</mujoco>
