# Launch of the built-in scenario pioneer-para: catavs up catavs/launch/pioneer-para.yaml --until-end
# (regenerate: python -m catavs.runtime.launch)
name: pioneer-para
router:
  port: 0
  start_timeout_s: 30.0
namespace: null
params:
  scenario: pioneer-para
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
- name: controller-pioneer
  service: controller-pioneer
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
    out: runs/pioneer-para.mcap
  restart: null
