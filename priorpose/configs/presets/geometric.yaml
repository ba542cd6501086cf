# Training-free baseline: align the category prior to the observed points (scaled ICP).
backend: geometric
priors: default
segmenter: tabletop
