# dogbo-sim: run one controller on one fidelity level, write its outcome and pictures.
#   dogbo-sim level=no_boom controller=9d duration_s=5
#   dogbo-sim 'params=[0.5,0.3,0.0,-1000,-150]' perturbation=0.2 seed=3
#   dogbo-sim controller=50d duration_s=5        (the VNMC, from its handover state)
defaults:
  - sim_schema             # the types (dogbo/apps/_schema.py): a bad value fails at once
  - controller: 5d         # conf/controller/*.yaml: 5d | 9d (reactive) | 50d (VNMC)
  - _self_

level: hardware          # hardware | simple_gears | no_boom
params: null             # free parameters in physical units; null = the documented nominal
duration_s: 30.0         # hardware trials last 30 s, map episodes 5 s
perturbation: 0.0        # p of the per-robot scale factors in [1-p, 1+p]
seed: 0                  # seed of the perturbation draw
nthread: 1
render: true             # robot picture (MuJoCo offscreen render, stick figure without OpenGL)

hydra:
  help:
    app_name: dogbo-sim
    header: |
      dogbo-sim: run one controller on one fidelity level; write its outcome and pictures.

      Simulates controller= (5d, 9d: the reactive controller; 50d: the VNMC, from its
      handover state) with params= (null: the nominal parameters) for duration_s seconds
      on level= (hardware, simple_gears, no_boom), optionally on a robot perturbed by
      ±perturbation (drawn from seed). Writes outcome.json, gait.png and robot.png into
      the run directory.

      Examples:
        dogbo-sim level=no_boom controller=9d duration_s=5
        dogbo-sim 'params=[0.5,0.3,0.0,-1000,-150]' perturbation=0.2 seed=3
        dogbo-sim controller=50d duration_s=5

    footer: |
      Use --hydra-help for Hydra's own options (launchers, sweepers, output directories).
  run:
    dir: outputs/sim/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/sim/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${controller.name}_${level}
  job:
    chdir: false
