# The eye-in-hand arm split across a robot and a base station (catavs deploy --help).
#   catavs certs make catavs/deploy/examples/arm-two-hosts.yaml      # CA, host certificates, users
#   catavs deploy check catavs/deploy/examples/arm-two-hosts.yaml
#   on the robot:  catavs deploy catavs/deploy/examples/arm-two-hosts.yaml --host robot
#   on the base:   catavs deploy catavs/deploy/examples/arm-two-hosts.yaml --host base
# The addresses are those of the network namespaces the tests create (10.77.0.x on a veth pair).
name: arm-two-hosts
params: {scenario: arm-eye-in-hand}
hosts:
  robot:
    address: 10.77.0.1
    local_port: 7450
    services:
      - {name: camera, service: camera}
      - {name: simulator, service: simulator}
  base:
    address: 10.77.0.2
    local_port: 7450
    services:
      - {name: tracker, service: tracker}
      - {name: features, service: features}
      - {name: controller-arm, service: controller-arm}
      - {name: recorder, service: recorder, params: {out: base.mcap}}
link:
  port: 7447
  certs: certs
  topics:
    - catavs/arm/camera/*        # frames and images to the tracker
    - catavs/arm/sim/*           # the robot's truth, states, executed commands, watchdog, end: recorded
    - catavs/arm/controller/*    # commands and status to the driver
  images: {format: jpeg, jpeg_quality: 80, scale: 1.0}
  lease_ms: 1000
watchdog: {command_timeout_ms: 200, feature_timeout_ms: 200}
