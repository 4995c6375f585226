# Default simulated kart camera (fgloc simulate): 640x480 pinhole with mild barrel distortion, mounted
# 0.5 m ahead of the rear axle, 1.2 m above the ground, pitched 0.40 rad down (horizon near row 92).
model: pinhole
width: 640
height: 480
K: [350.0, 0.0, 320.0, 0.0, 350.0, 240.0, 0.0, 0.0, 1.0]
dist: [-0.05, 0.01, 0.0, 0.0, 0.0]
extrinsics: {x: 0.5, y: 0.0, z: 1.2, roll: 0.0, pitch: 0.40, yaw: 0.0}
