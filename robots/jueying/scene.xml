<mujoco model="jueying scene">
  <include file="jueying.xml"/>
  <statistic center="0 0 0.3" extent="1.2"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-20" offwidth="1280" offheight="720"/>
  </visual>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="512"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <!-- priority 1: the floor's friction is the contact's friction, so scenarios can change it. -->
    <geom name="floor" type="plane" size="0 0 0.05" material="groundplane" contype="2" conaffinity="3"
          condim="3" friction="1.0 0.02 0.001" priority="1"/>
  </worldbody>
</mujoco>
