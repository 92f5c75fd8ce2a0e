# fidelity level the feature map is simulated on
level: no_boom
