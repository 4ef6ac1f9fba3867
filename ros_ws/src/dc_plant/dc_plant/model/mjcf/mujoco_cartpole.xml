<!--
  Cart-pole for dc-control (built-in plant model 'mujoco_cartpole').

  A cart on a frictionless rail (slide joint 'cart', along x) carries a pole on a frictionless
  hinge ('pole', about y; angle 0 is upright, positive tips the pole towards +x). One motor
  pushes the cart with force = ctrl newtons (gear 1), ctrl limited to [-20, 20] N.
  Masses and inertias are explicit (no inertia from geoms) so that the closed-form
  linearisation in dc_plant/test/test_mujoco_plant.py reads them from the MjModel:
    cart: 1 kg;  pole: 0.1 kg, 1 m long, centre of mass 0.5 m above the hinge,
    inertia about its centre of mass 0.1 * 1^2 / 12 kg m^2 (a thin rod).
  Semi-implicit Euler at 0.01 s; the plant steps 4 of them per control step (0.04 s).
  Contacts are off (geoms are only for looks) and no joint is limited: the dynamics are
  smooth everywhere; failure limits are the plant's state_limits, not constraints.
  Keyframe 'upright': everything at zero, pole up; open-loop unstable.
-->
<mujoco model="dc_cartpole">
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <geom name="rail" type="capsule" fromto="-2 0 0 2 0 0" size="0.01" rgba="0.5 0.5 0.5 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="cart" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="cart" type="box" size="0.1 0.05 0.05" rgba="0.2 0.4 0.8 1"/>
      <body name="pole" pos="0 0 0">
        <joint name="pole" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0.5" mass="0.1" diaginertia="0.00833333333333333 0.00833333333333333 1e-6"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 1" size="0.02" rgba="0.8 0.3 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="cart" gear="1" ctrllimited="true" ctrlrange="-20 20"/>
  </actuator>
  <keyframe>
    <key name="upright" qpos="0 0" qvel="0 0" ctrl="0"/>
  </keyframe>
</mujoco>
