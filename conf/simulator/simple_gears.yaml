# fidelity level the feature map is simulated on
level: simple_gears
