# dogbo-elites: MAP-Elites behaviour map of a controller on a fidelity level (IT&E, SPEC §6).
#   dogbo-elites controller=5d simulator=no_boom
#   dogbo-elites -m simulator=simple_gears,no_boom export=assets/maps   (also write shipped maps)
#   dogbo-elites evaluations=2000 init=500 descriptor.bins.speed=5        (a quick, coarse map)
# A killed build resumes: run the same command again; it continues at the generation it was in.
defaults:
  - controller: 5d        # conf/controller/*.yaml
  - simulator: hardware   # conf/simulator/*.yaml: the level MAP-Elites simulates
  - _self_

evaluations: 20000        # simulation budget: 5 s episodes (that of the 20,000-point 5-D feature map)
init: 2000                # uniform random controllers before variation starts
batch_size: 500           # offspring per generation (one batched simulation)
episode_s: 5.0
seed: 0
iso_sigma: 0.01           # iso+line variation (Vassiliades & Mouret 2018) on the unit cube
line_sigma: 0.2
descriptor:               # dogbo.behaviour: ranges in physical units, bins per dimension
  ranges:
    step_period: [0.05, 0.40]   # s
    speed: [0.70, 1.60]         # m/s
    torso_pitch: [0.00, 0.15]   # rad
  bins:
    step_period: 10
    speed: 10
    torso_pitch: 10
nthread: 2
cache_dir: ${oc.env:DOGBO_CACHE,${oc.env:HOME}/.cache/dogbo}/elites
export: null              # directory to export the finished map into, e.g. assets/maps
progress: true

hydra:
  run:
    dir: outputs/elites/${controller.name}_${simulator.level}/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/elites/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${controller.name}_${simulator.level}
  job:
    chdir: false
