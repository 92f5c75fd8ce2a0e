# dogbo-map: simulate a controller's feature map ("big simulation", SPEC §6) into the cache.
#   dogbo-map controller=5d simulator=no_boom grid_size=200
#   dogbo-map -m simulator=hardware,simple_gears,no_boom          (one map per level)
#   dogbo-map controller=9d export=assets/maps                     (also write a shipped map)
# A killed build resumes: run the same command again; only missing shards are simulated.
defaults:
  - map_schema            # the types (dogbo/apps/_schema.py): a bad value fails at once
  - controller: 5d        # conf/controller/*.yaml: name, grid_size
  - simulator: hardware   # conf/simulator/*.yaml: level
  - _self_

grid_size: ${controller.grid_size}   # Sobol points (SPEC §6: 20,000 / 100,000 / 200,000)
episode_s: 5.0            # map episodes are 5 s (hardware trials 30 s)
seed: 0                   # Sobol scramble seed
shard_size: 1000          # points simulated (and saved) at a time
nthread: 1                # MuJoCo batch threads per worker
workers: 2                # processes simulating shards in parallel (2 x 1 thread: 1.32x faster than 1 x 2 on 2 cores)
cache_dir: ${oc.env:DOGBO_CACHE,${oc.env:HOME}/.cache/dogbo}/maps
export: null              # directory to export the finished map into, e.g. assets/maps
progress: true            # tqdm progress bar over points

hydra:
  help:
    app_name: dogbo-map
    header: |
      dogbo-map: simulate a controller's feature map on a fidelity level, into the cache.

      grid_size Sobol points of the controller's box, each simulated for episode_s seconds
      on simulator=; their DoG features and walking cost are what the BO methods' kernels
      use (dogbo-run map.source=cache). Shards of shard_size points are saved as they
      finish, so a killed build resumes where it stopped; a finished map is found in
      cache_dir by its content key; export= also writes it as a shipped map.

      Examples:
        dogbo-map controller=5d simulator=no_boom grid_size=200
        dogbo-map -m simulator=hardware,simple_gears,no_boom
        dogbo-map controller=9d export=assets/maps

    footer: |
      Use --hydra-help for Hydra's own options (launchers, sweepers, output directories).
  run:
    dir: outputs/map/${controller.name}_${simulator.level}/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/map/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${controller.name}_${simulator.level}
  job:
    chdir: false
