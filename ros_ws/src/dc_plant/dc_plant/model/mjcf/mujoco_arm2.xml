<!--
  Two-link arm in a vertical plane for dc-control (built-in plant 'mujoco_arm2').

  The shoulder hinge 'shoulder' is fixed to the world; the elbow hinge 'elbow' sits at the
  end of the upper arm. Both turn about -y, so with angle 0 a link points along +x
  (horizontal) and a positive angle lifts it; 'elbow' is measured relative to the upper arm.
  Two torque motors (gear 1): 'shoulder' with ctrl in [-10, 10] N m, 'elbow' in [-4, 4] N m.
  Explicit inertials (thin rods): upper arm 1 kg, 0.5 m, centre of mass at 0.25 m; forearm
  0.5 kg, 0.4 m, centre of mass at 0.2 m. Joint damping 0.05 N m s/rad (MuJoCo's Euler
  integrator treats damping implicitly).
  Semi-implicit Euler at 0.01 s; the plant steps 4 of them per control step (0.04 s).
  Contacts off, no joint limits. Keyframe 'hold': shoulder 0.5 rad up, elbow 0.8 rad down
  (relative), at rest. It gives no ctrl: dc_plant computes the torques that hold this pose
  against gravity with mj_inverse (about 5.2 and 0.94 N m).
-->
<mujoco model="dc_arm2">
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.05"/>
  </default>
  <worldbody>
    <body name="upper_arm" pos="0 0 1">
      <joint name="shoulder"/>
      <inertial pos="0.25 0 0" mass="1" diaginertia="1e-4 0.0208333333333333 0.0208333333333333"/>
      <geom name="upper_arm" type="capsule" fromto="0 0 0 0.5 0 0" size="0.03" rgba="0.2 0.4 0.8 1"/>
      <body name="forearm" pos="0.5 0 0">
        <joint name="elbow"/>
        <inertial pos="0.2 0 0" mass="0.5" diaginertia="5e-5 0.00666666666666667 0.00666666666666667"/>
        <geom name="forearm" type="capsule" fromto="0 0 0 0.4 0 0" size="0.025" rgba="0.8 0.3 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" gear="1" ctrllimited="true" ctrlrange="-10 10"/>
    <motor name="elbow" joint="elbow" gear="1" ctrllimited="true" ctrlrange="-4 4"/>
  </actuator>
  <keyframe>
    <key name="hold" qpos="0.5 -0.8" qvel="0 0"/>
  </keyframe>
</mujoco>
