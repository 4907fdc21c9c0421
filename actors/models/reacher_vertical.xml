<!-- ReacherVertical: a 2-DoF arm in the vertical x-z plane, under gravity, reaching a target.
     Written for this project from the facts sheet (shared/specs/ENVIRONMENTS.md, section 1).
     The target is a mocap body (the original moves a static body by
     editing model.body_pos). -->
<mujoco model="reacher_vertical">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="RK4" gravity="0 0 -9.81"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
  </default>
  <worldbody>
    <!-- The arena: four planes, all colliding (planes are infinite for collision). -->
    <geom name="floor" type="plane" pos="0 0 0" size=".4 .2 10"/>
    <geom name="wall1" type="plane" pos="-.682843 0 .282843" zaxis="1 0 1" size=".4 .2 10"/>
    <geom name="wall2" type="plane" pos=".682843 0 .282843" zaxis="-1 0 1" size=".4 .2 10"/>
    <geom name="background" type="plane" pos="0 .2 .5" zaxis="0 -1 0" size=".4 .2 10"/>
    <body name="body0" pos="0 0 .25">
      <joint name="joint0" type="hinge" axis="0 -1 0" pos="0 0 0" limited="false"/>
      <geom name="link0" type="capsule" fromto="0 0 0 0.2 0 0" size=".02"/>
      <body name="body1" pos="0.2 0 0">
        <joint name="joint1" type="hinge" axis="0 -1 0" pos="0 0 0" limited="true" range="-3.0 3.0"/>
        <geom name="link1" type="capsule" fromto="0 0 0 0.2 0 0" size=".02"/>
        <body name="fingertip" pos="0.21 0 0">
          <geom name="fingertip" type="sphere" size=".02"/>
        </body>
      </body>
    </body>
    <body name="target" pos="0 0 .3" mocap="true">
      <geom name="target" type="sphere" size=".04" mass="0" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="joint0" joint="joint0" ctrllimited="true" ctrlrange="-1 1" gear="200"/>
    <motor name="joint1" joint="joint1" ctrllimited="true" ctrlrange="-1 1" gear="200"/>
  </actuator>
</mujoco>
