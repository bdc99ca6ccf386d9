# Launch of the built-in scenario arm-eye-to-hand: catavs up catavs/launch/arm-eye-to-hand.yaml --until-end
# (regenerate: python -m catavs.runtime.launch)
name: arm-eye-to-hand
router:
  port: 0
  start_timeout_s: 30.0
namespace: null
params:
  scenario: arm-eye-to-hand
restart:
  policy: on-failure
  max_restarts: 3
  backoff_s: 0.5
  backoff_max_s: 5.0
services:
- name: camera
  service: camera
  params:
    format: raw
  restart: null
- name: tracker
  service: tracker
  params: {}
  restart: null
- name: features
  service: features
  params: {}
  restart: null
- name: controller-arm
  service: controller-arm
  params: {}
  restart: null
- name: simulator
  service: simulator
  params:
    mode: lockstep
  restart: null
- name: recorder
  service: recorder
  params:
    out: runs/arm-eye-to-hand.mcap
  restart: null
