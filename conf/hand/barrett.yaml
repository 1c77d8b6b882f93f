# Barrett BH-280 (data/hands/barrett/README.md)
name: barrett
metadata: ${asset:data/hands/barrett/grasp.yaml}
