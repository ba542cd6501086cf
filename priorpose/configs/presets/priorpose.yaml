# The shipped PriorPose model (cpu-small, trained on SynthNOCS train; see docs/model_zoo.md),
# the tabletop segmenter and the shipped category classifier for predict(frame) without masks.
backend: priorpose
checkpoint: ../../assets/models/priorpose-cpu-small.safetensors
priors: default
segmenter: tabletop
classifier: learned
