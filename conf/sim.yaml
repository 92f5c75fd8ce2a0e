# dogbo-sim: run one controller on one fidelity level, write its outcome and pictures.
#   dogbo-sim level=no_boom controller=9d duration_s=5
#   dogbo-sim 'params=[0.5,0.3,0.0,-1000,-150]' perturbation=0.2 seed=3
level: hardware          # hardware | simple_gears | no_boom
controller: 5d           # 5d | 9d
params: null             # free parameters in physical units; null = the documented nominal
duration_s: 30.0         # hardware trials last 30 s, map episodes 5 s
perturbation: 0.0        # p of the per-robot scale factors in [1-p, 1+p]
seed: 0                  # seed of the perturbation draw
nthread: 1
render: true             # robot picture (MuJoCo offscreen render, stick figure without OpenGL)

hydra:
  run:
    dir: outputs/sim/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    chdir: false
