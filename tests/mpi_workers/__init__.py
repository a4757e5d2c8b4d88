"""Scripts that the MPI tests start under ``mpiexec``, and the helper that starts them."""
