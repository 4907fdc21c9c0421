<!-- Striker: the 7-DoF arm ("arm3d", as in pusher.xml) with a paddle strikes a ball toward a
     heavy goal "coaster" with three walls, no gravity. Written for this project from the facts
     sheet (shared/specs/ENVIRONMENTS.md, section 5). -->
<mujoco model="striker">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <default>
    <joint armature="0.04" damping="1" limited="true"/>
    <!-- condim 1 and zero friction: frictionless contacts; nothing collides unless it says so. -->
    <geom friction="0 0 0" density="300" margin="0.002" condim="1" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" pos="0 .5 -.325" size="1 1 .1" contype="1" conaffinity="1"/>
    <body name="r_shoulder_pan_link" pos="0 -0.6 0">
      <geom name="e1" type="sphere" pos="-.06 .05 .2" size=".05"/>
      <geom name="e2" type="sphere" pos=".06 .05 .2" size=".05"/>
      <geom name="e1p" type="sphere" pos="-.06 .09 .2" size=".03"/>
      <geom name="e2p" type="sphere" pos=".06 .09 .2" size=".03"/>
      <geom name="sp" type="capsule" fromto="0 0 -.4 0 0 .2" size=".1"/>
      <joint name="r_shoulder_pan_joint" type="hinge" pos="0 0 0" axis="0 0 1" range="-2.2854 1.714602" damping="1.0"/>
      <body name="r_shoulder_lift_link" pos="0.1 0 0">
        <geom name="sl" type="capsule" fromto="0 -.1 0 0 .1 0" size=".1"/>
        <joint name="r_shoulder_lift_joint" type="hinge" pos="0 0 0" axis="0 1 0" range="-0.5236 1.3963" damping="1.0"/>
        <body name="r_upper_arm_roll_link" pos="0 0 0">
          <geom name="uar" type="capsule" fromto="-.1 0 0 .1 0 0" size=".02"/>
          <joint name="r_upper_arm_roll_joint" type="hinge" pos="0 0 0" axis="1 0 0" range="-1.5 1.7" damping="0.1"/>
          <body name="r_upper_arm_link" pos="0 0 0">
            <geom name="ua" type="capsule" fromto="0 0 0 .4 0 0" size=".06"/>
            <body name="r_elbow_flex_link" pos="0.4 0 0">
              <geom name="ef" type="capsule" fromto="0 -.02 0 0 .02 0" size=".06"/>
              <joint name="r_elbow_flex_joint" type="hinge" pos="0 0 0" axis="0 1 0" range="-2.3213 0" damping="0.1"/>
              <body name="r_forearm_roll_link" pos="0 0 0">
                <geom name="fr" type="capsule" fromto="-.1 0 0 .1 0 0" size=".02"/>
                <joint name="r_forearm_roll_joint" type="hinge" pos="0 0 0" axis="1 0 0" range="-1.5 1.5" damping="0.1"/>
                <body name="r_forearm_link" pos="0 0 0">
                  <geom name="fa" type="capsule" fromto="0 0 0 .291 0 0" size=".05"/>
                  <body name="r_wrist_flex_link" pos="0.321 0 0">
                    <geom name="wf" type="capsule" fromto="0 -.02 0 0 .02 0" size=".01"/>
                    <joint name="r_wrist_flex_joint" type="hinge" pos="0 0 0" axis="0 1 0" range="-1.094 0" damping="0.1"/>
                    <body name="r_wrist_roll_link" pos="0 0 0">
                      <joint name="r_wrist_roll_joint" type="hinge" pos="0 0 0" axis="1 0 0" range="-1.5 1.5" damping="0.1"/>
                      <geom name="wr_bar" type="capsule" fromto="0 -.1 0 0 .1 0" size=".02" contype="1" conaffinity="1"/>
                      <body name="tips_arm" pos="0 0 0">
                        <!-- The paddle. -->
                        <geom name="tip_arml" type="box" pos=".017 0 0" size=".003 .12 .05" contype="1" conaffinity="1"/>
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
    <body name="object" pos="0 0 -0.270">
      <geom name="object" type="sphere" size=".05" contype="1" conaffinity="0"/>
      <joint name="obj_slidey" type="slide" pos="0 0 0" axis="0 1 0" range="-10.3213 10.3" damping="0.5" armature="0.1"/>
      <joint name="obj_slidex" type="slide" pos="0 0 0" axis="1 0 0" range="-10.3213 10.3" damping="0.5" armature="0.1"/>
    </body>
    <body name="goal" pos="0 0 -0.323">
      <!-- Free joint: it inherits the default armature (0.04); the coaster makes the body heavy. -->
      <joint name="goal_free" type="free" pos="0 0 0" limited="false" damping="0"/>
      <geom name="goal_marker" type="box" size=".01 .01 .01"/>
      <body name="goal_wall1" pos="0 0 0">
        <geom name="goal_wall1" type="box" pos="0 .075 .04" size=".032 .001 .04" contype="0" conaffinity="1"/>
      </body>
      <body name="coaster" pos="0 0 0">
        <geom name="coaster" type="cylinder" size=".08 .001" density="1000000"/>
      </body>
      <body name="goal_wall2" pos="0 0 0" axisangle="0 0 1 0.785">
        <geom name="goal_wall2" type="box" pos="0 .075 .04" size=".032 .001 .04" contype="0" conaffinity="1"/>
      </body>
      <body name="goal_wall3" pos="0 0 0" axisangle="0 0 1 -0.785">
        <geom name="goal_wall3" type="box" pos="0 .075 .04" size=".032 .001 .04" contype="0" conaffinity="1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="r_shoulder_pan" joint="r_shoulder_pan_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
    <motor name="r_shoulder_lift" joint="r_shoulder_lift_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
    <motor name="r_upper_arm_roll" joint="r_upper_arm_roll_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
    <motor name="r_elbow_flex" joint="r_elbow_flex_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
    <motor name="r_forearm_roll" joint="r_forearm_roll_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
    <motor name="r_wrist_flex" joint="r_wrist_flex_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
    <motor name="r_wrist_roll" joint="r_wrist_roll_joint" ctrllimited="true" ctrlrange="-3 3" gear="1"/>
  </actuator>
</mujoco>
