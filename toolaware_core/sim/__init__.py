"""MuJoCo live simulation of a workcell: scene, depth camera, scripted obstacles, scenarios, live loop."""
