<!--
  Virtual Myorobotics arm-shoulder system (myod's MuJoCo model).

  Units: metres, kilograms, seconds, newtons. Physics at 1 kHz. z points up, x to the front, y to the
  arm's outside (lateral).

  Bodies (masses chosen near the Myorobotics arm's printed links):
    scapula       fixed; carries the origins of the shoulder muscles on a ring of radius 0.12 m, 0.06 m
                  above the shoulder centre (world z = 1.2 m).
    humeral_head  0.05 kg; three slide joints under the ball joint. The socket is the upper limit of
                  shoulder_dz (hard, solreflimit 4 ms); below it a weak 300 N/m spring is all that holds
                  the head, so when the tendons go slack the arm's weight pulls the head out of the socket
                  (dislocation). Lateral slides are stiff (glenoid rim, 40000 N/m, +-10 mm).
    upper_arm     0.6 kg, 0.30 m; ball joint "shoulder" (cone limit 110 deg, damping 0.2 N m s/rad).
    forearm       0.4 kg, 0.28 m; hinge "elbow" (flexion towards +x, 0..140 deg, damping 0.05 N m s/rad).
    hand          0.1 kg at the forearm tip; site "tip" is the attachment point for scenario loads.

  Muscles: 11 pull-only series-elastic tendons. Each is a spatial tendon with a position actuator:
    ctrl = motor rest length (m), act = actual motor position (first-order lag, timeconst 50 ms),
    kp = spring stiffness 2000 N/m, kv = 0 (a slack tendon must not pull), forcerange -80..0 N.
    Spring elongation = max(0, tendon length - act).
  Shoulder ring (8): origin angle k*45 deg from +x towards +y; insertions 0.10 m down the humerus on a
  0.03 m ring, twisted +-35 deg alternately so that pairs also turn the arm about its long axis.
  Elbow (2): biceps (front) flexes, triceps (behind the hinge, olecranon site) extends.
  Across both (1): biarticular runs from the front of the scapula to the forearm.
-->
<mujoco model="myoarm">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81">
    <!-- No contacts in the free arm (links pass each other; scenarios that need contacts enable them). -->
    <flag contact="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
    <site size="0.006" rgba="0.9 0.3 0.2 1"/>
    <tendon width="0.003" rgba="0.9 0.6 0.2 1"/>
    <default class="muscle">
      <position kp="2000" kv="0" timeconst="0.05" forcerange="-80 0" ctrlrange="0 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.5 -1 2.5" dir="-0.3 0.5 -1"/>
    <geom name="floor" type="plane" size="1 1 0.01" rgba="0.3 0.3 0.3 1"/>
    <geom name="stand" type="cylinder" fromto="-0.25 0 0 -0.25 0 1.3" size="0.03"/>
    <body name="scapula" pos="0 0 1.2">
      <geom type="box" pos="-0.1 0 0.08" size="0.1 0.16 0.02" rgba="0.5 0.5 0.55 1"/>
      <site name="o_shoulder_front"      pos=" 0.1200  0.0000 0.06"/>
      <site name="o_shoulder_front_lat"  pos=" 0.0849  0.0849 0.06"/>
      <site name="o_shoulder_lat"        pos=" 0.0000  0.1200 0.06"/>
      <site name="o_shoulder_back_lat"   pos="-0.0849  0.0849 0.06"/>
      <site name="o_shoulder_back"       pos="-0.1200  0.0000 0.06"/>
      <site name="o_shoulder_back_med"   pos="-0.0849 -0.0849 0.06"/>
      <site name="o_shoulder_med"        pos=" 0.0000 -0.1200 0.06"/>
      <site name="o_shoulder_front_med"  pos=" 0.0849 -0.0849 0.06"/>
      <site name="o_biarticular"         pos=" 0.0600  0.0000 0.04"/>
      <site name="socket" pos="0 0 0" size="0.004" rgba="0.2 0.8 0.2 1"/>

      <body name="humeral_head">
        <inertial pos="0 0 0" mass="0.05" diaginertia="2e-5 2e-5 2e-5"/>
        <joint name="shoulder_dx" type="slide" axis="1 0 0" range="-0.01 0.01" stiffness="40000" damping="60"/>
        <joint name="shoulder_dy" type="slide" axis="0 1 0" range="-0.01 0.01" stiffness="40000" damping="60"/>
        <joint name="shoulder_dz" type="slide" axis="0 0 1" range="-0.08 0" stiffness="300" damping="10"
               solreflimit="0.004 1"/>
        <geom type="sphere" size="0.03" rgba="0.85 0.85 0.9 1"/>

        <body name="upper_arm">
          <joint name="shoulder" type="ball" range="0 110" damping="0.2" armature="0.001"/>
          <inertial pos="0 0 -0.15" mass="0.6" diaginertia="0.0046 0.0046 0.0003"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.30" size="0.025"/>
          <site name="i_shoulder_front"      pos=" 0.0246  0.0172 -0.10"/>
          <site name="i_shoulder_front_lat"  pos=" 0.0295  0.0052 -0.10"/>
          <site name="i_shoulder_lat"        pos="-0.0172  0.0246 -0.10"/>
          <site name="i_shoulder_back_lat"   pos="-0.0052  0.0295 -0.10"/>
          <site name="i_shoulder_back"       pos="-0.0246 -0.0172 -0.10"/>
          <site name="i_shoulder_back_med"   pos="-0.0295 -0.0052 -0.10"/>
          <site name="i_shoulder_med"        pos=" 0.0172 -0.0246 -0.10"/>
          <site name="i_shoulder_front_med"  pos=" 0.0052 -0.0295 -0.10"/>
          <site name="o_biceps"              pos=" 0.0250  0.0000 -0.08"/>
          <site name="o_triceps"             pos="-0.0250  0.0000 -0.08"/>

          <body name="forearm" pos="0 0 -0.30">
            <joint name="elbow" type="hinge" axis="0 -1 0" range="0 140" damping="0.05" armature="0.0005"/>
            <inertial pos="0 0 -0.14" mass="0.4" diaginertia="0.0026 0.0026 0.0002"/>
            <geom type="capsule" fromto="0 0 0.02 0 0 -0.28" size="0.02"/>
            <site name="i_biceps"      pos=" 0.0250 0 -0.05"/>
            <site name="i_biarticular" pos=" 0.0200 0 -0.07"/>
            <site name="i_triceps"     pos="-0.0300 0  0.02"/>
            <body name="hand" pos="0 0 -0.28">
              <inertial pos="0 0 0" mass="0.1" diaginertia="5e-5 5e-5 5e-5"/>
              <geom type="sphere" size="0.03" rgba="0.9 0.8 0.7 1"/>
              <site name="tip" pos="0 0 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <spatial name="shoulder_front"><site site="o_shoulder_front"/><site site="i_shoulder_front"/></spatial>
    <spatial name="shoulder_front_lat"><site site="o_shoulder_front_lat"/><site site="i_shoulder_front_lat"/></spatial>
    <spatial name="shoulder_lat"><site site="o_shoulder_lat"/><site site="i_shoulder_lat"/></spatial>
    <spatial name="shoulder_back_lat"><site site="o_shoulder_back_lat"/><site site="i_shoulder_back_lat"/></spatial>
    <spatial name="shoulder_back"><site site="o_shoulder_back"/><site site="i_shoulder_back"/></spatial>
    <spatial name="shoulder_back_med"><site site="o_shoulder_back_med"/><site site="i_shoulder_back_med"/></spatial>
    <spatial name="shoulder_med"><site site="o_shoulder_med"/><site site="i_shoulder_med"/></spatial>
    <spatial name="shoulder_front_med"><site site="o_shoulder_front_med"/><site site="i_shoulder_front_med"/></spatial>
    <spatial name="biceps"><site site="o_biceps"/><site site="i_biceps"/></spatial>
    <spatial name="triceps"><site site="o_triceps"/><site site="i_triceps"/></spatial>
    <spatial name="biarticular"><site site="o_biarticular"/><site site="i_biarticular"/></spatial>
  </tendon>

  <actuator>
    <position class="muscle" name="shoulder_front" tendon="shoulder_front"/>
    <position class="muscle" name="shoulder_front_lat" tendon="shoulder_front_lat"/>
    <position class="muscle" name="shoulder_lat" tendon="shoulder_lat"/>
    <position class="muscle" name="shoulder_back_lat" tendon="shoulder_back_lat"/>
    <position class="muscle" name="shoulder_back" tendon="shoulder_back"/>
    <position class="muscle" name="shoulder_back_med" tendon="shoulder_back_med"/>
    <position class="muscle" name="shoulder_med" tendon="shoulder_med"/>
    <position class="muscle" name="shoulder_front_med" tendon="shoulder_front_med"/>
    <position class="muscle" name="biceps" tendon="biceps"/>
    <position class="muscle" name="triceps" tendon="triceps"/>
    <position class="muscle" name="biarticular" tendon="biarticular"/>
  </actuator>

  <sensor>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
  </sensor>
</mujoco>
