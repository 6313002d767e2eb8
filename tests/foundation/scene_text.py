"""A small valid scenario file, the base the scenario and run-settings tests edit.

A wall, a cart ``box_a`` that one event moves and a chair ``box_b``; start (0, 0, 0), goal
(2, 0).
"""

SMALL_SCENE = """
name = "tiny"
[robot]
start = [0.0, 0.0, 0.0]
[goal]
position = [2.0, 0.0]
[[objects]]
name = "wall"
class = "wall"
size = [0.1, 4.0, 1.0]
position = [3.0, 0.0]
[[objects]]
name = "box_a"
class = "cart"
size = [0.4, 0.4, 0.5]
position = [1.0, 1.0]
[[objects]]
name = "box_b"
class = "chair"
size = [0.4, 0.4, 0.5]
position = [1.0, -1.0]
[[events]]
time = 1.0
object = "box_a"
move_to = [1.0, 0.8]
"""
