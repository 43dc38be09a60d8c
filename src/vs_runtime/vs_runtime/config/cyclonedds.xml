<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS settings for camera images to stock ROS 2 subscribers (measured, see DESIGN.md):
  a 640x480 rgb8 frame is ~900 KiB, which overflows a Fast DDS reader's default ~208 KiB UDP
  receive buffer; every lost fragment then waits for Cyclone's heartbeat (100 ms by default) before
  it is repaired, and a 30 Hz stream arrives partly and late. A 10 ms heartbeat keeps 30 Hz; for
  100 Hz the receiving host also needs a 4 MiB buffer (sysctl net.core.rmem_max=4194304).
  Our runtime loads this file itself; ROS 2 users of rmw_cyclonedds_cpp point CYCLONEDDS_URI at it.
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain id="any">
    <Internal>
      <HeartbeatInterval>10ms</HeartbeatInterval>
      <SocketReceiveBufferSize min="default" max="4MB"/>
    </Internal>
  </Domain>
</CycloneDDS>
