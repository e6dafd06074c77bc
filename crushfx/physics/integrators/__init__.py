"""Time integrators: explicit (symplectic Euler, Verlet), implicit Euler, and the serialized whole-frame kernel
that runs an explicit step's phases for small scenes."""
