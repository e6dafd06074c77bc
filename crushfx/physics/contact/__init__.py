"""Contact: walls, boxes and presses (raycast colliders)."""
