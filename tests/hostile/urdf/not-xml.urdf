robot: arm
joints: [j1, j2]
