<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820, kinematics only.
     Built from the published Denavit-Hartenberg parameters (classic DH, a_i = 0):
       d1 = 0.360 m (base to shoulder), d3 = 0.420 m (shoulder to elbow),
       d5 = 0.400 m (elbow to wrist), d7 = 0.126 m (wrist to flange),
       alpha = -90, +90, +90, -90, -90, +90, 0 deg,
     and the data-sheet joint limits A1..A7 = +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg,
     max joint speeds 85, 85, 100, 75, 130, 135, 135 deg/s.
     Each joint origin is Tz(d_{i-1}) Rx(alpha_{i-1}) of the previous DH row; joint i rotates about its local z.
     At q = 0 the arm stands straight up; the flange is at (0, 0, 1.306) m with identity orientation.
     Joint directions follow the DH convention (they may differ in sign from the KUKA pendant for some axes).
     Collision geometry (jaxplan.robot.links: each cylinder is checked as the capsule over its axis, its ends
     rounded by its radius): base r 110 mm; shoulder column r 90 mm up to the shoulder; upper arm (link 3,
     shoulder to elbow) r 80 mm; forearm (link 5, elbow to wrist) r 70 mm; wrist (link 7) r 60 mm from the
     wrist centre to the flange plane (its cap ends there). Approximate housing radii of the iiwa 14's
     drawing, rounded up. Links 2, 4, 6 are the joint housings, inside the capsules' rounded ends. -->
<robot name="kuka_lbr_iiwa_14_r820">
  <link name="iiwa_link_0">
    <collision><origin xyz="0 0 0.055" rpy="0 0 0"/><geometry><cylinder radius="0.11" length="0.11"/></geometry></collision>
  </link>
  <link name="iiwa_link_1">
    <collision><origin xyz="0 0 0.26" rpy="0 0 0"/><geometry><cylinder radius="0.09" length="0.2"/></geometry></collision>
  </link>
  <link name="iiwa_link_2"/>
  <link name="iiwa_link_3">
    <collision><origin xyz="0 0 0.21" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.42"/></geometry></collision>
  </link>
  <link name="iiwa_link_4"/>
  <link name="iiwa_link_5">
    <collision><origin xyz="0 0 0.20" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.4"/></geometry></collision>
  </link>
  <link name="iiwa_link_6"/>
  <link name="iiwa_link_7">
    <collision><origin xyz="0 0 0.033" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.066"/></geometry></collision>
  </link>
  <link name="iiwa_link_ee"/>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728390" upper="2.967059728390" effort="320" velocity="1.483529864195"/>
  </joint>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <origin xyz="0 0 0.3600" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094395102393" upper="2.094395102393" effort="320" velocity="1.483529864195"/>
  </joint>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <origin xyz="0 0 0.0000" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728390" upper="2.967059728390" effort="176" velocity="1.745329251994"/>
  </joint>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <origin xyz="0 0 0.4200" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094395102393" upper="2.094395102393" effort="176" velocity="1.308996938996"/>
  </joint>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <origin xyz="0 0 0.0000" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967059728390" upper="2.967059728390" effort="110" velocity="2.268928027593"/>
  </joint>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <origin xyz="0 0 0.4000" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094395102393" upper="2.094395102393" effort="40" velocity="2.356194490192"/>
  </joint>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <origin xyz="0 0 0.0000" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326190990" upper="3.054326190990" effort="40" velocity="2.356194490192"/>
  </joint>
  <joint name="iiwa_joint_ee" type="fixed">
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee"/>
    <origin xyz="0 0 0.1260" rpy="0 0 0"/>
  </joint>
</robot>
