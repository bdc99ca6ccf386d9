# The eye-in-hand task on a base station driving a UR arm that runs ROS 2 with rmw_zenoh
# (its rmw_zenohd router on link.port, ros2_control's forward_velocity_controller, a camera driver).
#   catavs certs make catavs/deploy/examples/arm-ros2-robot.yaml      # the base's certificate and users
#   catavs deploy check catavs/deploy/examples/arm-ros2-robot.yaml
#   on the robot:  start rmw_zenohd with the router config (access control) printed by
#                  catavs deploy catavs/deploy/examples/arm-ros2-robot.yaml --host robot --dry-run
#   on the base:   catavs deploy catavs/deploy/examples/arm-ros2-robot.yaml --host base
# 192.0.2.0/24 is the documentation range (RFC 5737): put YOUR robot's and base station's addresses
# (IPv4, IPv6 or host names). catavs sends nothing anywhere until you do.
name: arm-ros2-robot
params: {scenario: arm-eye-in-hand}
hosts:
  robot:
    kind: ros2                  # ROS 2 + rmw_zenoh: no catavs service runs there
    address: 192.0.2.10
  base:
    address: 192.0.2.20
    local_port: 7450
    services:
      - {name: tracker, service: tracker}
      - {name: features, service: features}
      - {name: controller-arm, service: controller-arm}
      - name: simulator         # the driver: ROS 2 robot, client session to the robot's rmw_zenohd
        service: simulator
        params:
          ros2:
            domain_id: 0
            namespace: /ur
            joint_velocity_topic: forward_velocity_controller/commands
            joint_state_topic: joint_states
            image_topic: camera/image_raw      # the robot's camera is the camera source
      - {name: recorder, service: recorder, params: {out: base.mcap}}
link:
  port: 7447                    # rmw_zenohd's port on the robot
  tls: false                    # rmw_zenohd's default transport (the driver's session is plain TCP)
  certs: certs
  topics:                       # the robot's access-control rules for the base's driver session
    - 0/ur/**                   # ROS_DOMAIN_ID 0, namespace /ur: commands, joint states, images
    - "@ros2_lv/0/**"           # the graph: our node, publishers and subscriptions (ros2 node/topic list)
  lease_ms: 1000
watchdog: {command_timeout_ms: 200, feature_timeout_ms: 200}
