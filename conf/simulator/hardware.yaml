# fidelity level the feature map is simulated on
level: hardware
