"""GGUI drawing shared by the interactive window and the offscreen recorder. Reads fields; never writes state."""
