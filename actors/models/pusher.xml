<!-- Pusher: a 7-DoF arm pushes a (near-massless) cylinder to a goal on a table, no gravity.
     Written for this project from the facts sheet (shared/specs/ENVIRONMENTS.md, section 4).
     The arm kinematics ("arm3d") are shared with striker.xml. -->
<mujoco model="pusher">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <default>
    <joint armature="0.04" damping="1" limited="true"/>
    <!-- condim 1: frictionless contacts; nothing collides unless it says so. -->
    <geom friction=".8 .1 .1" density="300" margin="0.002" condim="1" contype="0" conaffinity="0"/>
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
                      <geom name="wr_finger_l" type="capsule" fromto="0 -.1 0 .1 -.1 0" size=".02" contype="1" conaffinity="1"/>
                      <geom name="wr_finger_r" type="capsule" fromto="0 .1 0 .1 .1 0" size=".02" contype="1" conaffinity="1"/>
                      <body name="tips_arm" pos="0 0 0">
                        <geom name="tip_arml" type="sphere" pos=".1 -.1 0" size=".01"/>
                        <geom name="tip_armr" type="sphere" pos=".1 .1 0" size=".01"/>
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
    <!-- The object: mass about 1.3e-8 kg, so armature (0.04) and damping (0.5) dominate. -->
    <body name="object" pos="0.45 -0.05 -0.275">
      <geom name="object_shell" type="sphere" size=".05" density="0.00001"/>
      <geom name="object" type="cylinder" size=".05 .05" density="0.00001" contype="1" conaffinity="0"/>
      <joint name="obj_slidey" type="slide" pos="0 0 0" axis="0 1 0" range="-10.3213 10.3" damping="0.5"/>
      <joint name="obj_slidex" type="slide" pos="0 0 0" axis="1 0 0" range="-10.3213 10.3" damping="0.5"/>
    </body>
    <body name="goal" pos="0.45 -0.05 -0.323">
      <geom name="goal" type="cylinder" size=".08 .001" density="0.00001"/>
      <joint name="goal_slidey" type="slide" pos="0 0 0" axis="0 1 0" range="-10.3213 10.3" damping="0.5"/>
      <joint name="goal_slidex" type="slide" pos="0 0 0" axis="1 0 0" range="-10.3213 10.3" damping="0.5"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="r_shoulder_pan" joint="r_shoulder_pan_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
    <motor name="r_shoulder_lift" joint="r_shoulder_lift_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
    <motor name="r_upper_arm_roll" joint="r_upper_arm_roll_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
    <motor name="r_elbow_flex" joint="r_elbow_flex_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
    <motor name="r_forearm_roll" joint="r_forearm_roll_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
    <motor name="r_wrist_flex" joint="r_wrist_flex_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
    <motor name="r_wrist_roll" joint="r_wrist_roll_joint" ctrllimited="true" ctrlrange="-2 2" gear="1"/>
  </actuator>
</mujoco>
