"""``soundact bench``: this machine's floors and the library's speed against them (and against LeRobot)."""
