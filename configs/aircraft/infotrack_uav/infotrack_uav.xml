<?xml version="1.0"?>
<!--
  infotrack_uav: a small fixed-wing camera UAV for the infotrack simulator.

  Source of the aerodynamic data: R. W. Beard and T. W. McLain, "Small Unmanned Aircraft: Theory
  and Practice", Princeton University Press, 2012, Appendix E (Aerosonde UAV parameters, Table E.2)
  and the lift/drag model of section 4.2 (eqs. 4.9-4.11: the sigmoid blend of linear lift and
  flat-plate lift with M = 50, alpha0 = 0.4712 rad; parasitic drag C_Dp = 0.0437 plus induced drag
  with e = 0.9). Geometry (S = 0.55 m2, b = 2.8956 m, c = 0.18994 m) and every non-dimensional
  coefficient are the published ones; the post-stall drag blends to 2 sin^2(alpha) (flat plate).

  Our choices (not from the book):
  * Mass 8 kg instead of 13.5 kg, inertias scaled by the mass ratio (8 / 13.5), so that the
    aircraft cruises at 20 m/s (paper Table 2) at CL = 0.58 (alpha about 5 deg) and stalls near
    12 m/s (CL_max about 1.63), well below the cruise speed.
  * A direct thrust model instead of the book's propeller: T = T_static * throttle *
    max(0, 1 - V / V_max) with T_static = 40 N and V_max = 40 m/s (an electric motor with a fixed
    pitch propeller, thrust falling linearly with airspeed), acting along the body x axis through
    the CG. Throttle 0..1 in fcs/throttle-pos-norm.
  * Surface limits +-20 deg; servo lag 0.05 s and motor lag 0.2 s are applied by the backend
    (flightsim/jsbsim_vehicle.py) before it writes fcs/*-cmd-norm and fcs/throttle-pos-norm.
  * The lift due to elevator uses the published C_L_delta_e = -0.36 as printed.

  Sign conventions of the commands (normalised -1..1): aileron positive rolls right (C_l_da > 0),
  elevator positive is trailing edge down (nose-down moment, C_m_de < 0), rudder positive gives a
  nose-left moment (C_n_dr < 0).
-->
<fdm_config name="infotrack_uav" version="2.0" release="ALPHA"
            xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">

  <fileheader>
    <author>infotrack project</author>
    <description>Small fixed-wing camera UAV with Aerosonde coefficients (Beard and McLain 2012, App. E)</description>
    <reference refID="BM2012" author="R. W. Beard, T. W. McLain"
               title="Small Unmanned Aircraft: Theory and Practice, Appendix E" date="2012"/>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.55 </wingarea>
    <wingspan unit="M"> 2.8956 </wingspan>
    <chord unit="M"> 0.18994 </chord>
    <htailarea unit="M2"> 0.0 </htailarea>
    <htailarm unit="M"> 0.0 </htailarm>
    <vtailarea unit="M2"> 0.0 </vtailarea>
    <vtailarm unit="M"> 0.0 </vtailarm>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 0.4885 </ixx>
    <iyy unit="KG*M2"> 0.6726 </iyy>
    <izz unit="KG*M2"> 1.0424 </izz>
    <ixz unit="KG*M2"> 0.0713 </ixz>
    <emptywt unit="KG"> 8.0 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <ground_reactions>
    <contact type="STRUCTURE" name="NOSE">
      <location unit="M"> <x> -0.6 </x> <y> 0 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEFT_WING">
      <location unit="M"> <x> 0.1 </x> <y> -1.45 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="RIGHT_WING">
      <location unit="M"> <x> 0.1 </x> <y> 1.45 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
  </ground_reactions>

  <external_reactions>
    <!-- Direct thrust model (ours): T[N] = 40 * throttle * max(0, 1 - V / 40 m/s), in lbf. -->
    <force name="thrust" frame="BODY" unit="LBS">
      <function>
        <product>
          <value> 8.99236 </value>  <!-- 40 N in lbf -->
          <property> fcs/throttle-pos-norm </property>
          <max>
            <value> 0.0 </value>
            <difference>
              <value> 1.0 </value>
              <quotient>
                <property> velocities/vt-fps </property>
                <value> 131.2336 </value>  <!-- 40 m/s in ft/s -->
              </quotient>
            </difference>
          </max>
        </product>
      </function>
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <direction> <x> 1 </x> <y> 0 </y> <z> 0 </z> </direction>
    </force>
  </external_reactions>

  <flight_control name="infotrack_uav FCS">
    <!-- Memoryless surface scaling (+-20 deg). The servo lag (0.05 s) and motor lag (0.2 s) are
         applied by the flightsim JSBSim backend before it writes the commands, so that the
         initial trim is exact (JSBSim filters start from zero). -->
    <property value="0.0"> fcs/throttle-pos-norm </property>
    <channel name="Surfaces">
      <pure_gain name="fcs/aileron-pos-rad">
        <input> fcs/aileron-cmd-norm </input>
        <gain> 0.349066 </gain>
        <clipto> <min> -0.349066 </min> <max> 0.349066 </max> </clipto>
      </pure_gain>
      <pure_gain name="fcs/elevator-pos-rad">
        <input> fcs/elevator-cmd-norm </input>
        <gain> 0.349066 </gain>
        <clipto> <min> -0.349066 </min> <max> 0.349066 </max> </clipto>
      </pure_gain>
      <pure_gain name="fcs/rudder-pos-rad">
        <input> fcs/rudder-cmd-norm </input>
        <gain> 0.349066 </gain>
        <clipto> <min> -0.349066 </min> <max> 0.349066 </max> </clipto>
      </pure_gain>
    </channel>
  </flight_control>

  <aerodynamics>
    <axis name="LIFT">
      <function name="aero/force/lift_alpha">
        <description>Lift vs alpha, B&amp;M eq. 4.9 blend (CL0 0.28, CLa 3.45, M 50, alpha0 0.4712)</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <table>
            <independentVar lookup="row"> aero/alpha-rad </independentVar>
            <tableData>
               -1.5708  -0.0000
               -1.0472  -0.7500
               -0.6981  -0.6330
               -0.5236  -0.5072
               -0.4363  -1.0911
               -0.3491  -0.9227
               -0.2618  -0.6232
               -0.1745  -0.3221
               -0.1396  -0.2017
               -0.1047  -0.0813
               -0.0698   0.0391
               -0.0349   0.1596
                0.0000   0.2800
                0.0349   0.4004
                0.0698   0.5209
                0.1047   0.6413
                0.1396   0.7617
                0.1745   0.8821
                0.2094   1.0026
                0.2443   1.1230
                0.2793   1.2433
                0.3142   1.3634
                0.3491   1.4815
                0.3840   1.5878
                0.4189   1.6282
                0.4363   1.5677
                0.4538   1.4029
                0.4712   1.1358
                0.4887   0.8532
                0.5236   0.5452
                0.6109   0.5407
                0.6981   0.6330
                1.0472   0.7500
                1.5708   0.0000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/lift_elevator">
        <description>Lift due to elevator, CL_de = -0.36</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> fcs/elevator-pos-rad </property>
          <value> -0.36 </value>
        </product>
      </function>
    </axis>

    <axis name="DRAG">
      <function name="aero/force/drag_alpha">
        <description>Drag vs alpha: CDp 0.0437 + induced (e 0.9, AR 15.24), flat plate post stall</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <table>
            <independentVar lookup="row"> aero/alpha-rad </independentVar>
            <tableData>
               -1.5708   2.0437
               -1.0472   1.5437
               -0.6981   0.8700
               -0.5236   0.5134
               -0.4363   0.1265
               -0.3491   0.0640
               -0.2618   0.0527
               -0.1745   0.0461
               -0.1396   0.0446
               -0.1047   0.0439
               -0.0698   0.0437
               -0.0349   0.0443
                0.0000   0.0455
                0.0349   0.0474
                0.0698   0.0500
                0.1047   0.0532
                0.1396   0.0572
                0.1745   0.0618
                0.2094   0.0670
                0.2443   0.0730
                0.2793   0.0796
                0.3142   0.0869
                0.3491   0.0952
                0.3840   0.1062
                0.4189   0.1306
                0.4363   0.1598
                0.4538   0.2128
                0.4712   0.2921
                0.4887   0.3812
                0.5236   0.5166
                0.6109   0.7012
                0.6981   0.8700
                1.0472   1.5437
                1.5708   2.0437
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/drag_beta">
        <description>Sideslip drag (ours, small): 0.1 beta^2</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> aero/beta-rad </property>
          <property> aero/beta-rad </property>
          <value> 0.1 </value>
        </product>
      </function>
    </axis>

    <axis name="SIDE">
      <function name="aero/force/side">
        <description>Side force: CY_beta -0.98, CY_dr -0.17 (CY_p = CY_r = 0)</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <sum>
            <product> <value> -0.98 </value> <property> aero/beta-rad </property> </product>
            <product> <value> -0.17 </value> <property> fcs/rudder-pos-rad </property> </product>
          </sum>
        </product>
      </function>
    </axis>

    <axis name="ROLL">
      <function name="aero/moment/roll">
        <description>Roll: Cl_beta -0.12, Cl_p -0.26, Cl_r 0.14, Cl_da 0.08, Cl_dr 0.105</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <sum>
            <product> <value> -0.12 </value> <property> aero/beta-rad </property> </product>
            <product> <value> -0.26 </value> <property> aero/bi2vel </property>
                      <property> velocities/p-aero-rad_sec </property> </product>
            <product> <value> 0.14 </value> <property> aero/bi2vel </property>
                      <property> velocities/r-aero-rad_sec </property> </product>
            <product> <value> 0.08 </value> <property> fcs/aileron-pos-rad </property> </product>
            <product> <value> 0.105 </value> <property> fcs/rudder-pos-rad </property> </product>
          </sum>
        </product>
      </function>
    </axis>

    <axis name="PITCH">
      <function name="aero/moment/pitch">
        <description>Pitch: Cm0 -0.02338, Cm_alpha -0.38, Cm_q -3.6, Cm_de -0.5</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/cbarw-ft </property>
          <sum>
            <value> -0.02338 </value>
            <product> <value> -0.38 </value> <property> aero/alpha-rad </property> </product>
            <product> <value> -3.6 </value> <property> aero/ci2vel </property>
                      <property> velocities/q-aero-rad_sec </property> </product>
            <product> <value> -0.5 </value> <property> fcs/elevator-pos-rad </property> </product>
          </sum>
        </product>
      </function>
    </axis>

    <axis name="YAW">
      <function name="aero/moment/yaw">
        <description>Yaw: Cn_beta 0.25, Cn_p 0.022, Cn_r -0.35, Cn_da 0.06, Cn_dr -0.032</description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <sum>
            <product> <value> 0.25 </value> <property> aero/beta-rad </property> </product>
            <product> <value> 0.022 </value> <property> aero/bi2vel </property>
                      <property> velocities/p-aero-rad_sec </property> </product>
            <product> <value> -0.35 </value> <property> aero/bi2vel </property>
                      <property> velocities/r-aero-rad_sec </property> </product>
            <product> <value> 0.06 </value> <property> fcs/aileron-pos-rad </property> </product>
            <product> <value> -0.032 </value> <property> fcs/rudder-pos-rad </property> </product>
          </sum>
        </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
