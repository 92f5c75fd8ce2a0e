# SE kernel on the simulated Determinants of Gait, k(phi(x), phi(x'))
name: dog
options: {}
