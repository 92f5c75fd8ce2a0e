# random search over the candidate grid (no model): the baseline that shows how hard a setting is
name: random
options: {}
