<!--
  L-shape suction gripper (offset; the one used on the real robot): a mount plate 169 x 138 x 38 mm starting
  6.5 mm from the flange; the cup axis is parallel to the flange axis, offset 72 mm along the flange x axis; the
  cup tip is 86.5 mm beyond the flange; the hose and cup are a collision cylinder of radius 18 mm running 160 mm
  back from the tip. `tcp` is at the cup centre with z the suction axis; `cup` is the last
  10 mm of the cup, the suction contact surface.
-->
<mujoco model="gripper_l">
  <worldbody>
    <body name="base" gravcomp="1">
      <geom name="plate" type="box" size="0.0845 0.069 0.019" pos="0 0 0.0255" mass="0.5"
            contype="1" conaffinity="6" group="3" rgba="0.3 0.3 0.35 1"/>
      <geom name="hose" type="cylinder" size="0.018 0.075" pos="0.072 0 0.0015" mass="0.1"
            contype="1" conaffinity="6" group="3" rgba="0.3 0.3 0.35 1"/>
      <geom name="cup" type="cylinder" size="0.018 0.005" pos="0.072 0 0.0815" mass="0.01"
            contype="1" conaffinity="6" group="3" rgba="0.1 0.6 0.9 1" condim="3"/>
      <site name="tcp" pos="0.072 0 0.0865" size="0.004" rgba="1 0 0 1" group="4"/>
    </body>
  </worldbody>
</mujoco>
