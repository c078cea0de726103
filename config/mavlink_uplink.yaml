# Node mavlink_uplink: track estimates (/uav/odom) -> MAVLink 2 to PX4 or ArduPilot.
# The offline command `uav-camera-array uplink` reads the same section.
# Frames: ROS map ENU in, MAVLink local NED out. Units SI; time in seconds.
#
# Autopilot side, so it fuses what we send:
#   PX4 (messages: [odometry]): EKF2_EV_CTRL = 7 (horizontal + vertical position and
#     velocity, no yaw: we send an identity attitude with a large variance),
#     EKF2_HGT_REF as wanted, and a MAVLink instance on the port we talk to.
#   ArduPilot (messages: [vision_position_estimate, vision_speed_estimate] or [odometry]):
#     VISO_TYPE = 1 (MAVLink), EK3_SRC1_POSXY = 6, EK3_SRC1_VELXY = 6, EK3_SRC1_POSZ = 6
#     (ExternalNav), EK3_SRC1_YAW = 1 (compass), never 6.
#   GPS_INPUT instead (messages: [gps_input], origin.enabled: true): PX4 GPS_1_CONFIG /
#     ArduPilot GPS1_TYPE = 14 (MAVLink).
mavlink_uplink:
  ros__parameters:
    link:
      # pymavlink connection: udpin:HOST:PORT (we listen; PX4 SITL's onboard MAVLink
      # instance sends to 14540 and listens on 14580), udpout:HOST:PORT (we send first),
      # tcp:HOST:PORT (ArduPilot SITL: tcp:127.0.0.1:5762), or a serial device
      # /dev/ttyUSB0 or /dev/ttyUSB0,921600 (TELEM2 of a flight controller).
      connection: "udpin:127.0.0.1:14540"
      baud: 921600                  # serial baud rate when the connection string has none
      source_system: 1              # our system id: a companion computer uses the vehicle's
      source_component: 197         # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
      target_system: 0              # autopilot system id to follow; 0 = first autopilot heard
      heartbeat_timeout: 3.0        # s without autopilot HEARTBEAT -> link reported lost
      reconnect_after: 5.0          # s of autopilot silence -> close and reopen the connection
      backoff_initial: 0.5          # s before the first reconnect after a fault (doubles)
      backoff_max: 8.0              # s ceiling of the reconnect back-off
      connect_timeout: 2.0          # s a TCP connect may block
    # What goes out per estimate: any of odometry, vision_position_estimate,
    # vision_speed_estimate, att_pos_mocap, gps_input.
    messages: ["odometry"]
    max_rate: 30.0                  # Hz: at most this many estimates per second
    heartbeat_rate: 1.0             # Hz of our HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER)
    max_age: 0.25                   # s: older estimates (stamp vs now) are dropped, counted
    max_sigma: 1.0                  # m: estimates with larger 1-sigma position error dropped
    min_position_sigma: 0.01        # m: floor on each sent position standard deviation
    min_velocity_sigma: 0.05        # m/s: floor on each sent velocity standard deviation
    attitude_variance: 10.0         # rad^2: variance sent with the unmeasured (identity) attitude
    send_velocity: true             # false for pose-only input: speed messages are skipped
    track_id: -1                    # only this track id goes out; -1 = any
    input_topic: "/uav/odom"        # ROS node only: nav_msgs/Odometry input topic
    poll_rate: 50.0                 # ROS node only: Hz of the timer servicing the link
    odometry:
      frames: "auto"                # px4 (LOCAL_NED/LOCAL_NED), ardupilot (LOCAL_FRD/BODY_FRD), auto
      estimator_type: "vision"      # naive, vision, vio or mocap (MAV_ESTIMATOR_TYPE)
    origin:
      enabled: false                # true: send SET_GPS_GLOBAL_ORIGIN, allow gps_input
      latitude: 0.0                 # deg, WGS-84, of the map frame origin
      longitude: 0.0                # deg, WGS-84
      height: 0.0                   # m above the WGS-84 ellipsoid
      geoid_separation: 0.0         # m, geoid height N: MSL altitude = height - N
      send_global_origin: true      # send SET_GPS_GLOBAL_ORIGIN each time the autopilot is found
    gps_input:
      gps_id: 0                     # GPS instance on the autopilot
      fix_type: 3                   # GPS_FIX_TYPE reported (3 = 3D fix, 6 = RTK fixed)
      satellites_visible: 12        # satellite count reported
      ignore_flags: 0               # GPS_INPUT_IGNORE_FLAGS bitmask
      uere: 1.0                     # m per unit DOP: hdop = horizontal accuracy / uere
      leap_seconds: 18              # GPS - UTC, for time_week and time_week_ms
    signing:
      key_file: ""                  # path of a file holding 64 hex digits or a passphrase (as MAVProxy
                                    # 'signing setup' hashes it); "" = no signing
      link_id: 0                    # signing link id of this connection
      refuse_unsigned: false        # drop unsigned incoming messages (RADIO_STATUS excepted)
    timesync:
      enabled: true                 # TIMESYNC with the autopilot; stamps then in its clock
      interval: 1.0                 # s between our TIMESYNC requests
      max_rtt: 0.05                 # s: slower answers discarded
      answer: true                  # answer the autopilot's TIMESYNC requests
      min_samples: 3                # good answers before the autopilot clock is used
