<!--
  Franka Research 3 holding a forearm, written for pbsc from the numbers in
  shared/reference/fr3.md (kinematics, inertias, joint dynamics, servo gains).
  Visual geometry is built from primitives; no robot geom collides (contype/conaffinity 0).
  The gripper and the forearm are visual only and carry no mass.
  Units: m, kg, rad, N m.
-->
<mujoco model="fr3_forearm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <visual>
    <global azimuth="150" elevation="-25"/>
    <headlight diffuse="0.4 0.4 0.4" ambient="0.3 0.3 0.3"/>
  </visual>

  <default>
    <default class="fr3">
      <joint damping="0.21" armature="0.195" frictionloss="1.137"/>
      <geom contype="0" conaffinity="0" mass="0" group="2"/>
      <site group="3"/>
      <default class="link">
        <geom type="capsule" material="white"/>
      </default>
      <default class="cap">
        <geom type="cylinder" size="0.062 0.065" material="darkgrey"/>
      </default>
      <default class="hand">
        <geom type="box" material="black"/>
      </default>
      <default class="wrist">
        <joint armature="0.074"/>
      </default>
    </default>
  </default>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.6 0.7 0.8" rgb2="0.1 0.1 0.15"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.3" rgb2="0.3 0.32 0.35"
             width="300" height="300" mark="edge" markrgb="0.4 0.4 0.45"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.1"/>
    <material name="white" rgba="0.93 0.93 0.92 1" specular="0.4" shininess="0.5"/>
    <material name="darkgrey" rgba="0.25 0.25 0.27 1" specular="0.3"/>
    <material name="black" rgba="0.1 0.1 0.11 1" specular="0.2"/>
    <material name="skin" rgba="0.87 0.68 0.56 1" specular="0.1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0.5 -0.8 2.5" dir="-0.2 0.3 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="floor"/>

    <body name="fr3_link0" childclass="fr3">
      <geom class="link" type="cylinder" size="0.09 0.075" pos="0 0 0.075"/>
      <geom class="link" type="box" size="0.11 0.085 0.03" pos="-0.06 0 0.03"/>
      <geom class="cap" size="0.07 0.025" pos="0 0 0.17"/>

      <body name="fr3_link1" pos="0 0 0.333" gravcomp="1">
        <inertial pos="4.128e-07 -0.0181251 -0.0386036"
                  quat="0.998098 -0.0605364 0.00380499 0.0110109"
                  mass="2.92747" diaginertia="0.0239286 0.0227246 0.00610634"/>
        <joint name="fr3_joint1" range="-2.7437 2.7437"/>
        <geom class="link" size="0.065" fromto="0 0 -0.13 0 0 -0.06"/>

        <body name="fr3_link2" quat="1 -1 0 0" gravcomp="1">
          <inertial pos="0.00318289 -0.0743222 0.00881461"
                    quat="0.502599 0.584437 -0.465998 0.434366"
                    mass="2.93554" diaginertia="0.0629567 0.0411924 0.0246371"/>
          <joint name="fr3_joint2" range="-1.7837 1.7837"/>
          <geom class="cap"/>
          <geom class="link" size="0.06" fromto="0 -0.06 0 0 -0.25 0"/>

          <body name="fr3_link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <inertial pos="0.0407016 -0.00482006 -0.0289731"
                      quat="0.921025 -0.244161 0.155272 0.260745"
                      mass="2.2449" diaginertia="0.0267409 0.0189869 0.0171587"/>
            <joint name="fr3_joint3" range="-2.9007 2.9007"/>
            <geom class="cap" size="0.058 0.06" pos="0 0 -0.02"/>
            <geom class="link" size="0.055" fromto="0.01 0 0 0.0825 0 0"/>

            <body name="fr3_link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <inertial pos="-0.0459101 0.0630493 -0.00851879"
                        quat="0.438018 0.803311 0.00937812 0.403414"
                        mass="2.6156" diaginertia="0.05139 0.0372717 0.0160047"/>
              <joint name="fr3_joint4" range="-3.0421 -0.1518"/>
              <geom class="cap" size="0.058 0.06"/>
              <geom class="link" size="0.055" fromto="0 0.01 0 -0.0825 0.124 0"/>

              <body name="fr3_link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <inertial pos="-0.00160396 0.0292536 -0.0972966"
                          quat="0.919031 0.125604 0.0751531 -0.366003"
                          mass="2.32712" diaginertia="0.0579335 0.0449144 0.0130634"/>
                <joint name="fr3_joint5" range="-2.8065 2.8065" class="wrist"
                       frictionloss="0.763"/>
                <geom class="link" size="0.05" fromto="0 0 -0.26 0 0 -0.06"/>
                <geom class="link" size="0.045" fromto="0 0.04 -0.13 0 0.04 -0.02"/>
                <geom class="cap" size="0.055 0.05"/>

                <body name="fr3_link6" quat="1 1 0 0" gravcomp="1">
                  <inertial pos="0.0597131 -0.0410295 -0.0101693"
                            quat="0.621301 0.552665 0.510011 0.220081"
                            mass="1.81704" diaginertia="0.0175039 0.0161123 0.00193529"/>
                  <joint name="fr3_joint6" range="0.5445 4.5169" class="wrist"
                         frictionloss="0.44"/>
                  <geom class="cap" size="0.05 0.05"/>
                  <geom class="link" size="0.045" fromto="0 0 0 0.088 0 0"/>

                  <body name="fr3_link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <inertial pos="0.00452258 0.00862619 -0.0161633"
                              quat="0.727579 0.0978688 -0.24906 0.63168"
                              mass="0.627143"
                              diaginertia="0.000223836 0.000223642 5.64132e-07"/>
                    <joint name="fr3_joint7" range="-3.0159 3.0159" class="wrist"
                           frictionloss="0.248"/>
                    <geom class="cap" size="0.048 0.04" pos="0 0 0.03"/>
                    <geom class="link" type="cylinder" size="0.045 0.025" pos="0 0 0.08"/>
                    <geom class="cap" size="0.04 0.0035" pos="0 0 0.1035"/>
                    <site name="attachment_site" pos="0 0 0.107"/>

                    <!-- Hand, rotated -45 deg about the flange axis like Franka's hand;
                         fingers open along the hand's y axis, the forearm along its x. -->
                    <geom class="hand" name="hand" size="0.03 0.1 0.03" pos="0 0 0.137"
                          quat="0.92388 0 0 -0.382683"/>
                    <geom class="hand" name="left_finger" size="0.011 0.006 0.035"
                          pos="0.0311 0.0311 0.202" quat="0.92388 0 0 -0.382683"/>
                    <geom class="hand" name="right_finger" size="0.011 0.006 0.035"
                          pos="-0.0311 -0.0311 0.202" quat="0.92388 0 0 -0.382683"/>
                    <geom name="forearm" type="capsule" size="0.03" material="skin"
                          fromto="-0.06718 0.06718 0.207 0.06718 -0.06718 0.207"/>
                    <site name="ee" pos="0 0 0.207" size="0.008" rgba="1 0.3 0.1 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="fr3_actuator1" joint="fr3_joint1" gainprm="4500" biastype="affine"
             biasprm="0 -4500 -450" ctrlrange="-2.7437 2.7437" forcerange="-87 87"/>
    <general name="fr3_actuator2" joint="fr3_joint2" gainprm="4500" biastype="affine"
             biasprm="0 -4500 -450" ctrlrange="-1.7837 1.7837" forcerange="-87 87"/>
    <general name="fr3_actuator3" joint="fr3_joint3" gainprm="3500" biastype="affine"
             biasprm="0 -3500 -350" ctrlrange="-2.9007 2.9007" forcerange="-87 87"/>
    <general name="fr3_actuator4" joint="fr3_joint4" gainprm="3500" biastype="affine"
             biasprm="0 -3500 -350" ctrlrange="-3.0421 -0.1518" forcerange="-87 87"/>
    <general name="fr3_actuator5" joint="fr3_joint5" gainprm="2000" biastype="affine"
             biasprm="0 -2000 -200" ctrlrange="-2.8065 2.8065" forcerange="-12 12"/>
    <general name="fr3_actuator6" joint="fr3_joint6" gainprm="2000" biastype="affine"
             biasprm="0 -2000 -200" ctrlrange="0.5445 4.5169" forcerange="-12 12"/>
    <general name="fr3_actuator7" joint="fr3_joint7" gainprm="2000" biastype="affine"
             biasprm="0 -2000 -200" ctrlrange="-3.0159 3.0159" forcerange="-12 12"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853"
         ctrl="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
