<!-- One planar robot: the point-mass robot plus a yaw hinge and a heading
     marker. Its yaw is position-servoed to face the direction of travel (the
     plant sets the target from the commanded velocity each control step);
     translation is still commanded per axis, as in the paper. -->
<mujoco model="planar_robot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="robot">
      <joint type="slide" damping="0" frictionloss="0" armature="0"/>
      <geom type="cylinder" size="0.15 0.05" contype="0" conaffinity="0" mass="0" rgba="0.2 0.5 0.9 1"/>
      <velocity kv="200" forcerange="-5000 5000"/>
      <default class="yaw">
        <joint type="hinge" axis="0 0 1"/>
        <!-- kp = 2 N m/rad on Izz = 0.01125 kg m^2: natural frequency 13 rad/s,
             critically damped (dampratio 1); slower than the translation servo
             so heading changes look smooth. -->
        <position kp="2" dampratio="1" forcerange="-5 5"/>
      </default>
      <default class="heading">
        <geom type="box" size="0.07 0.02 0.012" pos="0.09 0 0.06" contype="0" conaffinity="0" mass="0" rgba="1 1 1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="robot" pos="0 0 0.051" childclass="robot">
      <!-- Same puck as point_mass_robot.xml: 1 kg, solid cylinder inertia. -->
      <inertial pos="0 0 0" mass="1" diaginertia="0.006458 0.006458 0.01125"/>
      <joint name="robot_x" axis="1 0 0"/>
      <joint name="robot_y" axis="0 1 0"/>
      <joint name="robot_yaw" class="yaw"/>
      <geom name="robot_shell"/>
      <geom name="robot_heading" class="heading"/>
    </body>
  </worldbody>

  <actuator>
    <velocity name="robot_vx" class="robot" joint="robot_x"/>
    <velocity name="robot_vy" class="robot" joint="robot_y"/>
    <position name="robot_yaw" class="yaw" joint="robot_yaw"/>
  </actuator>
</mujoco>
