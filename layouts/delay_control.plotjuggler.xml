<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="tracking" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.333333;0.333333;0.333333" count="3">
     <DockArea name="link 1 (joint1): position vs reference, rad">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/joint_states/joint1/position" color="#1f77b4"/>
       <curve name="/reference/points[0]/positions[0]" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="link 2 (joint2): position vs reference, rad">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/joint_states/joint2/position" color="#1f77b4"/>
       <curve name="/reference/points[0]/positions[1]" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="tracking error per link, deg (custom series)">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="tracking_error_link1_deg" color="#d62728"/>
       <curve name="tracking_error_link2_deg" color="#2ca02c"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="effort" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.500000;0.500000" count="2">
     <DockArea name="link 1: commanded vs applied torque, N m">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/effort_command/data[0]" color="#1f77b4"/>
       <curve name="/effort_controller/commands/data[0]" color="#ff7f0e"/>
       <curve name="/joint_states/joint1/effort" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="link 2: commanded vs applied torque, N m">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/effort_command/data[1]" color="#1f77b4"/>
       <curve name="/effort_controller/commands/data[1]" color="#ff7f0e"/>
       <curve name="/joint_states/joint2/effort" color="#2ca02c"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="loop diagnostics" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.200000;0.200000;0.200000;0.200000;0.200000" count="5">
     <DockArea name="loop rate, Hz">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/diagnostics/delay_control/predictor_controller/predictor_controller: control loop/loop_rate_hz" color="#1f77b4"/>
       <curve name="/diagnostics/delay_control/plant_sim/plant_sim: arm simulation/loop_rate_hz" color="#ff7f0e"/>
       <curve name="/diagnostics/delay_control/delay_relay/delay_relay: delay channel/loop_rate_hz" color="#2ca02c"/>
       <curve name="/diagnostics/delay_control/trajectory_generator/trajectory_generator: reference generator/loop_rate_hz" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="period p99, ms">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/diagnostics/delay_control/predictor_controller/predictor_controller: control loop/period_p99_ms" color="#1f77b4"/>
       <curve name="/diagnostics/delay_control/plant_sim/plant_sim: arm simulation/period_p99_ms" color="#ff7f0e"/>
       <curve name="/diagnostics/delay_control/delay_relay/delay_relay: delay channel/period_p99_ms" color="#2ca02c"/>
       <curve name="/diagnostics/delay_control/trajectory_generator/trajectory_generator: reference generator/period_p99_ms" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="execution time per tick, average, us">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/diagnostics/delay_control/predictor_controller/predictor_controller: control loop/execution_time.average" color="#1f77b4"/>
       <curve name="/diagnostics/delay_control/plant_sim/plant_sim: arm simulation/execution_time.average" color="#ff7f0e"/>
       <curve name="/diagnostics/delay_control/delay_relay/delay_relay: delay channel/execution_time.average" color="#2ca02c"/>
       <curve name="/diagnostics/delay_control/trajectory_generator/trajectory_generator: reference generator/execution_time.average" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="missed deadlines">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/diagnostics/delay_control/predictor_controller/predictor_controller: control loop/missed_deadlines" color="#1f77b4"/>
       <curve name="/diagnostics/delay_control/plant_sim/plant_sim: arm simulation/missed_deadlines" color="#ff7f0e"/>
       <curve name="/diagnostics/delay_control/delay_relay/delay_relay: delay channel/missed_deadlines" color="#2ca02c"/>
       <curve name="/diagnostics/delay_control/trajectory_generator/trajectory_generator: reference generator/missed_deadlines" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="relay: applied delay mean / p99, ms">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/diagnostics/delay_control/delay_relay/delay_relay: delay channel/applied_delay_mean_ms" color="#1f77b4"/>
       <curve name="/diagnostics/delay_control/delay_relay/delay_relay: delay channel/applied_delay_p99_ms" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad MCAP"/>
 </Plugins>
 <customMathEquations>
  <snippet name="tracking_error_link1_deg">
   <global></global>
   <function>return (value - v1) * 180 / math.pi</function>
   <linked_source>/reference/points[0]/positions[0]</linked_source>
   <additional_sources>
    <v1>/joint_states/joint1/position</v1>
   </additional_sources>
  </snippet>
  <snippet name="tracking_error_link2_deg">
   <global></global>
   <function>return (value - v1) * 180 / math.pi</function>
   <linked_source>/reference/points[0]/positions[1]</linked_source>
   <additional_sources>
    <v1>/joint_states/joint2/position</v1>
   </additional_sources>
  </snippet>
 </customMathEquations>
 <snippets/>
</root>
