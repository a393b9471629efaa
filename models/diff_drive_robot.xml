<!-- One differential-drive robot, sized like a ROBOTIS TurtleBot3 Burger
     (turtlebot3_description, turtlebot3_burger.urdf; e-Manual specifications):
     wheel radius r = 0.033 m, track (wheel separation) b = 0.160 m, footprint
     138 x 178 mm, about 1 kg, two driven wheels and a rear ball caster.

     The chassis is on a free joint; the two wheels are hinges with velocity
     servos; the caster is a frictionless sphere (it carries load, nothing
     else). The controller drives the site "robot_handle", a point l ahead of
     the axle (the team builder moves it to plant.handle_offset), through the
     handle-point transformation in consensus_mj/plants/mujoco.py
     (docs/diff_drive.md).

     The chassis frame is the axle midpoint, at wheel-centre height r above the
     floor; x forward, z up. The team builder copies the body "robot" and its
     actuators once per agent, renaming "robot" to "agent_<i>", sets the wheel
     servo gain (plant.wheel_kv), the tyre friction (plant.friction), the
     handle offset, the total mass (plant.mass) and the shell colour. The
     values here are the defaults and make the file compile alone. -->
<mujoco model="diff_drive_robot">
  <compiler angle="radian" autolimits="true"/>
  <!-- implicitfast integrates the wheel servos' damping implicitly; the
       contacts (solref 0.02 s = 10 steps) are resolved stably at 2 ms. -->
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="robot">
      <!-- Visual and (if plant.contacts) robot-robot geoms: no floor contact
           (the floor is contype/conaffinity 2; the builder sets 1/1 when the
           scenario asks for robot-robot contacts). -->
      <geom type="box" contype="0" conaffinity="0" mass="0" rgba="0.2 0.5 0.9 1"/>
      <!-- Wheel servo: torque = kv (w_cmd - w). kv = 0.0033 N m s/rad gives
           the chassis a longitudinal damping 2 kv / r^2 = 6.1 N s/m, i.e. a
           drive time constant m / (2 kv / r^2) ~ 0.16 s (docs/diff_drive.md:
           the largest stiffness at which the wind that moves the handle point
           at d stays inside the tyre friction). forcerange 1.5 N m: the stall
           torque of the Burger's Dynamixel XL430-W250 (1.4 N m at 11.1 V). -->
      <velocity kv="0.0033" forcerange="-0.25 0.25"/>
      <default class="wheel">
        <!-- No joint damping or friction: the servo is the only drive force. -->
        <joint type="hinge" axis="0 1 0" damping="0" frictionloss="0" armature="0"/>
        <!-- Tyre contact: floor contacts only (conaffinity 2 pairs with the
             arena's contype 2; contype 0 keeps robots from touching each
             other). A sphere of the wheel radius, not a cylinder: it meets
             the floor in one point under the hub, like a crowned tyre. A
             cylinder touches with both rims (18 mm apart), which must scrub
             sideways whenever the robot turns: a Coulomb yaw torque of about
             mu N w / 2 per wheel that a soft servo cannot overcome (measured
             yaw-rate deficits of 10-40 %, docs/diff_drive.md). condim 3:
             sliding friction, no torsional or rolling friction. friction 1.0:
             rubber on a hard lab floor; priority 1 makes the tyre's friction,
             not the floor's, define the contact. solref 0.02 s, critically
             damped: MuJoCo's default, >= 2 timesteps. -->
        <geom type="sphere" size="0.033" contype="0" conaffinity="2" condim="3" priority="1"
              friction="1.0 0.005 0.0001" solref="0.02 1" mass="0" rgba="0.1 0.1 0.1 0"/>
      </default>
      <default class="rim">
        <!-- What the wheel looks like: an 18 mm wide disc, no contacts. -->
        <geom type="cylinder" size="0.033 0.009" zaxis="0 1 0" contype="0" conaffinity="0" mass="0"
              rgba="0.1 0.1 0.1 1"/>
      </default>
      <default class="caster">
        <!-- Ball caster: frictionless (condim 1, priority 1), load only. -->
        <geom type="sphere" size="0.01" contype="0" conaffinity="2" condim="1" priority="1" friction="0 0 0"
              solref="0.02 1" mass="0" rgba="0.6 0.6 0.6 1"/>
      </default>
      <default class="heading">
        <geom type="box" size="0.04 0.012 0.004" contype="0" conaffinity="0" mass="0" rgba="1 1 1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- Axle midpoint at z = r = 0.033 m. -->
    <body name="robot" pos="0 0 0.033" childclass="robot">
      <freejoint name="robot_free"/>
      <!-- Chassis without wheels: 0.943 kg (1.0 kg total with the two 0.0285 kg
           wheels), centre of mass 47 mm above the axle (the Burger URDF's
           base_link: z = 0.070 above a 0.023 m lower axle origin) but 10 mm
           behind it, not the Burger's 32 mm: only the tyres take horizontal
           forces, so the wheels carry 88 % of the weight (the caster 12 %),
           raising the traction limit. Inertia of a uniform
           0.138 x 0.138 x 0.15 m box: Ixx = m (w^2 + h^2) / 12 etc. -->
      <inertial pos="-0.01 0 0.02" mass="0.943" diaginertia="0.003265 0.003265 0.002993"/>
      <!-- Shell: 138 x 138 mm plates up to 0.15 m (the Burger's stack without
           the lidar), 5 mm above the floor. -->
      <geom name="robot_shell" size="0.069 0.069 0.071" pos="-0.032 0 0.043"/>
      <geom name="robot_heading" class="heading" pos="0.02 0 0.118"/>
      <!-- The controlled point: l = 0.08 m ahead of the axle (default
           plant.handle_offset = b / 2, where the drive is equally stiff
           against forces along and across the chassis), at the height of the
           centre of mass, so the wind applied here adds no pitch or roll
           torque beyond that of a force at the centre of mass. -->
      <site name="robot_handle" pos="0.08 0 0.02" size="0.012" rgba="1 1 1 1" group="1"/>
      <body name="robot_wheel_left" pos="0 0.08 0">
        <!-- Solid disc, m = 0.0285 kg (URDF wheel), r = 0.033 m, width 0.018 m:
             Iyy = m r^2 / 2, Ixx = Izz = m (3 r^2 + w^2) / 12. -->
        <inertial pos="0 0 0" mass="0.0285" diaginertia="8.53e-06 1.552e-05 8.53e-06"/>
        <joint name="robot_wheel_left" class="wheel"/>
        <geom name="robot_tyre_left" class="wheel"/>
        <geom name="robot_rim_left" class="rim"/>
      </body>
      <body name="robot_wheel_right" pos="0 -0.08 0">
        <inertial pos="0 0 0" mass="0.0285" diaginertia="8.53e-06 1.552e-05 8.53e-06"/>
        <joint name="robot_wheel_right" class="wheel"/>
        <geom name="robot_tyre_right" class="wheel"/>
        <geom name="robot_rim_right" class="rim"/>
      </body>
      <!-- Rear ball caster 81 mm behind the axle (URDF caster_back_link),
           its bottom on the floor: centre at z = 0.01 - r relative to the axle. -->
      <geom name="robot_caster" class="caster" pos="-0.081 0 -0.023"/>
      <!-- Front anti-tip skid, same sphere 2 mm above the floor: it touches
           only when the chassis pitches forward by 1.4 deg. Without it a
           robot with its centre of mass behind the axle noses over when it
           brakes at more than g 0.01 / 0.08 = 1.2 m/s^2; the paper's reference
           accelerates at up to 5 m/s^2. -->
      <geom name="robot_skid" class="caster" pos="0.081 0 -0.021"/>
    </body>
  </worldbody>

  <actuator>
    <velocity name="robot_wheel_left" class="robot" joint="robot_wheel_left"/>
    <velocity name="robot_wheel_right" class="robot" joint="robot_wheel_right"/>
  </actuator>
</mujoco>
