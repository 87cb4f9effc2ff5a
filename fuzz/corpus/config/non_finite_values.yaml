version: 1
params: { noise_sigma: .nan, flow: { dt: .inf } }
jobs: []
