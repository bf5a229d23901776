"""What a room is, as both sides must agree on it: its scene (floor and props), where each
player's play space sits (`Placement`), and the compiled room model with every avatar in it."""
