<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS for camera-sized messages on one machine: FASTRTPS_DEFAULT_PROFILES_FILE=examples/fastdds_large_images.xml
     for every process of the graph (the camera driver, recsm-ros2, its consumers).

     With Fast DDS's defaults a 384x1248 rgb8 image (1.4 MB) fits no shared-memory segment (0.5 MB) and goes over UDP
     in fragments into a 208 KB socket buffer: at sensor_data QoS (best effort) most are lost, measured on this
     project's machine (8 of 40 delivered at 3 Hz to an idle subscriber; reliable QoS delivers them by resending).
     Here: shared memory with 32 MB segments for what stays on the machine, and UDP with 4 MB buffers (the kernel's
     net.core.rmem_max must allow them) for the rest: 40 of 40 at sensor_data QoS. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_images</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_large_buffers</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_images</transport_id>
        <transport_id>udp_large_buffers</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
