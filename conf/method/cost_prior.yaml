# simulated cost map as the prior mean, SE kernel on x
name: cost_prior
options: {}
