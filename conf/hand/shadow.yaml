# Shadow Hand Lite (data/hands/shadow_lite/README.md)
name: shadow_lite
metadata: ${asset:data/hands/shadow_lite/grasp.yaml}
