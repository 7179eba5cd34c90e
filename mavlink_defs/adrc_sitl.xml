<?xml version="1.0"?>
<!-- The adrc-sitl MAVLink dialect: common.xml plus the attitude-loop observer telemetry.
     The Python binding mavlink_defs/adrc_sitl.py is generated from this file by
     pymavlink's mavgen (python -m mavlink_defs.dialect); do not edit the binding by hand.
     Message ids 54000-54099 are used by this dialect; PROTOCOL_VERSION (300) is
     MAVLink's standard message, added because pymavlink's common.xml lacks it. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ADRC_ATT_CONTROLLER">
      <description>Attitude-loop control law of the vehicle (parameter ATT_CTRL).</description>
      <entry value="0" name="ADRC_ATT_CONTROLLER_ADRC_GPC">
        <description>ADRC-GPC: ESO compensation, eq. (12), with the GPC law of eq. (28).</description>
      </entry>
      <entry value="1" name="ADRC_ATT_CONTROLLER_ADRC">
        <description>Linear ADRC, eq. (9)-(12).</description>
      </entry>
      <entry value="2" name="ADRC_ATT_CONTROLLER_PID">
        <description>PID on the attitude error (no observer: z1, z2, z3 are NaN).</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="300" name="PROTOCOL_VERSION">
      <description>Version and capability of the protocol (MAVLink's standard message, absent from the common.xml that ships with pymavlink; same fields, so the same CRC_EXTRA 217).</description>
      <field type="uint16_t" name="version">Currently active MAVLink version number * 100: v1.0 is 100, v2.0 is 200, etc.</field>
      <field type="uint16_t" name="min_version">Minimum MAVLink version supported</field>
      <field type="uint16_t" name="max_version">Maximum MAVLink version supported (set to the same value as version by default)</field>
      <field type="uint8_t[8]" name="spec_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
      <field type="uint8_t[8]" name="library_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
    </message>
    <message id="54000" name="ADRC_ESO_STATE">
      <description>Extended state observer of each channel of one loop (eq. (8)-(11)) and the virtual input u0 of eq. (12), after the control step at time_usec. From the autopilot (its component): the attitude loop, channels roll phi, pitch theta, yaw psi of the paper frame, in rad. From the onboard computer (MAV_COMP_ID_ONBOARD_COMPUTER): the position loop, channels x, y, z of the paper frame, in m (z1 m, z2 m/s, z3 and u0 m/s/s; disturbance is z3 times the mass, the total disturbance force in N).</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time since boot.</field>
      <field type="float[3]" name="z1">ESO output estimate z1 of the three channels (rad, or m for the position loop).</field>
      <field type="float[3]" name="z2">ESO rate estimate z2 (rad/s, or m/s).</field>
      <field type="float[3]" name="z3">ESO total-disturbance estimate z3 (rad/s/s, or m/s/s).</field>
      <field type="float[3]" name="u0">Virtual input u0 of the compensated channel (rad/s/s, or m/s/s); for PID the law output.</field>
      <field type="uint8_t" name="controller" enum="ADRC_ATT_CONTROLLER">Control law of the loop in use.</field>
      <extensions/>
      <field type="float[3]" name="disturbance">The total disturbance z3 in physical units: times the vehicle's mass, the force in N (position loop), or times its moment of inertia about each axis, the torque in N.m (attitude loop); NaN where the sender knows no mass or inertia (a flight stack without SIH_MASS, SIH_IXX, SIH_IYY, SIH_IZZ) or the loop has no observer.</field>
      <field type="float[3]" name="external">The external force on the airframe in N (position loop): the mass times the extended state of an observer beside the loop, not in it, on the measured velocity with the acceleration the thrust gives at the measured attitude (eq. (3)) as its input instead of the commanded one, so the inner loop's lag is not in it (the wind's drag, a payload); NaN where the sender knows no mass, has no such observer, or for the attitude loop.</field>
    </message>
  </messages>
</mavlink>
