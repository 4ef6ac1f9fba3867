<!--
  Double inverted pendulum on a cart for dc-control (built-in plant 'mujoco_double_pendulum').

  A cart on a frictionless rail (slide joint 'cart', along x) carries two poles in a chain:
  hinge 'pole1' on the cart and hinge 'pole2' at the tip of the first pole, both about y
  (angle 0 is upright; 'pole2' is measured relative to the first pole). One motor pushes the
  cart with force = ctrl newtons (gear 1), ctrl limited to [-20, 20] N.
  Explicit inertials (thin rods): cart 1 kg; each pole 0.1 kg, 0.5 m long, centre of mass
  at 0.25 m, inertia 0.1 * 0.5^2 / 12 kg m^2 about its centre of mass.
  Semi-implicit Euler at 0.01 s; the plant steps 4 of them per control step (0.04 s).
  Contacts off, no joint limits: smooth dynamics; failure limits are the plant's
  state_limits. Keyframe 'upright': both poles up, at rest; open-loop unstable.
-->
<mujoco model="dc_double_pendulum">
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <geom name="rail" type="capsule" fromto="-2 0 0 2 0 0" size="0.01" rgba="0.5 0.5 0.5 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="cart" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="cart" type="box" size="0.1 0.05 0.05" rgba="0.2 0.4 0.8 1"/>
      <body name="pole1" pos="0 0 0">
        <joint name="pole1" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0.25" mass="0.1" diaginertia="0.00208333333333333 0.00208333333333333 1e-6"/>
        <geom name="pole1" type="capsule" fromto="0 0 0 0 0 0.5" size="0.02" rgba="0.8 0.3 0.2 1"/>
        <body name="pole2" pos="0 0 0.5">
          <joint name="pole2" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 0.25" mass="0.1" diaginertia="0.00208333333333333 0.00208333333333333 1e-6"/>
          <geom name="pole2" type="capsule" fromto="0 0 0 0 0 0.5" size="0.02" rgba="0.9 0.6 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="cart" gear="1" ctrllimited="true" ctrlrange="-20 20"/>
  </actuator>
  <keyframe>
    <key name="upright" qpos="0 0 0" qvel="0 0 0" ctrl="0"/>
  </keyframe>
</mujoco>
