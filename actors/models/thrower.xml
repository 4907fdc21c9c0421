<!-- Thrower: a 7-DoF arm (almost massless: its inertia comes from armature 0.75) with a basket of
     seven fingers throws a ball into a box on the table, under gravity. Written for this project
     from the facts sheet (shared/specs/ENVIRONMENTS.md, section 6). -->
<mujoco model="thrower">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" gravity="0 0 -9.81" iterations="20" integrator="Euler"/>
  <default>
    <joint armature="0.75" damping="1" limited="true"/>
    <geom friction=".8 .1 .1" density="300" margin="0.002" condim="1" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" pos="0 .5 -.325" size="1 1 .1" contype="1" conaffinity="1"/>
    <body name="r_shoulder_pan_link" pos="0 -0.6 0">
      <geom name="e1" type="sphere" pos="-.06 .05 .2" size=".05" density="0.0001"/>
      <geom name="e2" type="sphere" pos=".06 .05 .2" size=".05" density="0.0001"/>
      <geom name="e1p" type="sphere" pos="-.06 .09 .2" size=".03" density="0.0001"/>
      <geom name="e2p" type="sphere" pos=".06 .09 .2" size=".03" density="0.0001"/>
      <geom name="sp" type="capsule" fromto="0 0 -.4 0 0 .2" size=".1" density="1"/>
      <joint name="r_shoulder_pan_joint" type="hinge" pos="0 0 0" axis="0 0 1" range="-0.4854 1.214602" damping="1.0"/>
      <body name="r_shoulder_lift_link" pos="0.1 0 0">
        <geom name="sl" type="capsule" fromto="0 -.1 0 0 .1 0" size=".1" density="0.0001"/>
        <joint name="r_shoulder_lift_joint" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.5236 0.7963" damping="1.0"/>
        <body name="r_upper_arm_roll_link" pos="0 0 0">
          <geom name="uar" type="capsule" fromto="-.1 0 0 .1 0 0" size=".02" density="0.0001"/>
          <joint name="r_upper_arm_roll_joint" type="hinge" pos="0 0 0" axis="1 0 0" range="-1.5 1.7" damping="1.0"/>
          <body name="r_upper_arm_link" pos="0 0 0">
            <geom name="ua" type="capsule" fromto="0 0 0 .4 0 0" size=".06" density="0.0001"/>
            <body name="r_elbow_flex_link" pos="0.4 0 0">
              <geom name="ef" type="capsule" fromto="0 -.02 0 0 .02 0" size=".06" density="0.0001"/>
              <joint name="r_elbow_flex_joint" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.7 0.7" damping="1.0"/>
              <body name="r_forearm_roll_link" pos="0 0 0">
                <geom name="fr" type="capsule" fromto="-.1 0 0 .1 0 0" size=".02" density="0.0001"/>
                <joint name="r_forearm_roll_joint" type="hinge" pos="0 0 0" axis="1 0 0" range="-1.5 1.5" damping="1.0"/>
                <body name="r_forearm_link" pos="0 0 0" axisangle="1 0 0 0.392">
                  <geom name="fa" type="capsule" fromto="0 0 0 0 0 .291" size=".05" density="0.0001"/>
                  <body name="r_wrist_flex_link" pos="0 0 0.321" axisangle="0 0 1 1.57">
                    <geom name="wf" type="capsule" fromto="0 -.02 0 0 .02 0" size=".01" density="0.0001"/>
                    <joint name="r_wrist_flex_joint" type="hinge" pos="0 0 0" axis="0 0 1" range="-1.0 1.0" damping="1.0"/>
                    <body name="r_wrist_roll_link" pos="0 0 0" axisangle="0 1 0 -1.178">
                      <joint name="r_wrist_roll_joint" type="hinge" pos="0 0 0" axis="0 1 0" range="0 2.25" damping="1.0"/>
                      <geom name="wr_bar" type="capsule" fromto="0 -.05 0 0 .05 0" size=".01" contype="1" conaffinity="1" density="0.0001"/>
                      <!-- The basket: seven fingers of three capsules each. -->
                      <body name="finger0" pos="0 0 0" axisangle="0 0 1 0.392">
                        <geom name="finger0_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger0_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger0_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                      </body>
                      <body name="finger1" pos="0 0 0" axisangle="0 0 1 1.57">
                        <geom name="finger1_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger1_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger1_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                      </body>
                      <body name="finger2" pos="0 0 0" axisangle="0 0 1 1.178">
                        <geom name="finger2_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger2_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger2_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                      </body>
                      <body name="finger3" pos="0 0 0" axisangle="0 0 1 0.785">
                        <geom name="finger3_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger3_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger3_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                      </body>
                      <body name="finger4" pos="0 0 0" axisangle="0 0 1 1.96">
                        <geom name="finger4_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger4_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger4_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                      </body>
                      <body name="finger5" pos="0 0 0" axisangle="0 0 1 2.355">
                        <geom name="finger5_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger5_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger5_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                      </body>
                      <body name="finger6" pos="0 0 0" axisangle="0 0 1 2.74">
                        <geom name="finger6_a" type="capsule" fromto="0 .025 0 0 .075 .075" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger6_b" type="capsule" fromto="0 .075 .075 0 .075 .15" size=".005" contype="1" conaffinity="1" density="0.0001"/>
                        <geom name="finger6_c" type="capsule" fromto="0 .075 .15 0 0 .225" size=".005" contype="1" conaffinity="1" density="0.0001"/>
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
    <body name="goal" pos="0.575 0.5 -0.328">
      <geom name="goal_plate" type="box" pos="0 0 .005" size=".075 .075 .001" contype="1" conaffinity="1" density="1000"/>
      <geom name="goal_wall_py" type="box" pos="0 .075 .034" size=".075 .001 .03" contype="1" conaffinity="0"/>
      <geom name="goal_wall_ny" type="box" pos="0 -.075 .034" size=".075 .001 .03" contype="1" conaffinity="0"/>
      <geom name="goal_wall_px" type="box" pos=".075 0 .034" size=".001 .075 .03" contype="1" conaffinity="0"/>
      <geom name="goal_wall_nx" type="box" pos="-.076 0 .034" size=".001 .075 .03" contype="1" conaffinity="0"/>
      <geom name="goal_corner1" type="capsule" fromto=".073 .073 .0075 .073 .073 .06" size=".005" contype="1" conaffinity="0"/>
      <geom name="goal_corner2" type="capsule" fromto=".073 -.073 .0075 .073 -.073 .06" size=".005" contype="1" conaffinity="0"/>
      <geom name="goal_corner3" type="capsule" fromto="-.073 .073 .0075 -.073 .073 .06" size=".005" contype="1" conaffinity="0"/>
      <geom name="goal_corner4" type="capsule" fromto="-.073 -.073 .0075 -.073 -.073 .06" size=".005" contype="1" conaffinity="0"/>
      <joint name="goal_slidey" type="slide" pos="0 0 0" axis="0 1 0" range="-10.3 10.3" damping="1.0"/>
      <joint name="goal_slidex" type="slide" pos="0 0 0" axis="1 0 0" range="-10.3 10.3" damping="1.0"/>
    </body>
    <body name="ball" pos="0.5 -0.8 0.275">
      <joint name="ball_free" type="free" armature="0" damping="0" limited="false"/>
      <geom name="ball" type="sphere" size=".03" density="25" contype="1" conaffinity="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="r_shoulder_pan" joint="r_shoulder_pan_joint" ctrllimited="true" ctrlrange="-10 10" gear="1"/>
    <motor name="r_shoulder_lift" joint="r_shoulder_lift_joint" ctrllimited="true" ctrlrange="-10 10" gear="1"/>
    <motor name="r_upper_arm_roll" joint="r_upper_arm_roll_joint" ctrllimited="true" ctrlrange="-10 10" gear="1"/>
    <motor name="r_elbow_flex" joint="r_elbow_flex_joint" ctrllimited="true" ctrlrange="-10 10" gear="1"/>
    <motor name="r_forearm_roll" joint="r_forearm_roll_joint" ctrllimited="true" ctrlrange="-15 15" gear="1"/>
    <motor name="r_wrist_flex" joint="r_wrist_flex_joint" ctrllimited="true" ctrlrange="-15 15" gear="1"/>
    <motor name="r_wrist_roll" joint="r_wrist_roll_joint" ctrllimited="true" ctrlrange="-15 15" gear="1"/>
  </actuator>
</mujoco>
