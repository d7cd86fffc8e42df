# gcrflow study configuration (SI units). The study stages add their sections here.
seed: 0
demo:
  particles: 300   # disks in the demo box
  steps: 50000     # time steps
