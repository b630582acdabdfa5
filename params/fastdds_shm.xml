<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile for large maps between processes on one machine: one 16 MB shared memory
     segment per participant and no UDPv4 transport (dropped UDP fragments stalled 800 kB messages
     at 10 Hz by 100 to 400 ms; with this profile p95 stayed under 8 ms).
     Use: FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/params/fastdds_shm.xml for every process of the
     system (the node and its peers; benchmarks/load_node.py --shm-profile sets it).
     All participants must then be on this machine. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>fastmap_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="fastmap_shm_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>fastmap_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
