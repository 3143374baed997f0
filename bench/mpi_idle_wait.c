/* What an MPI rank costs while it waits: the CPU time of ranks that wait for rank 0.
 *
 * The coupled fluid on several ranks can exchange with the DEM in two ways: each rank reads
 * and writes its own channel (each waits in a poll on its own files, docs/coupled_mpi.md), or
 * rank 0 alone talks to the DEM and scatters to the other ranks, which wait in an MPI
 * collective while the DEM works. This program measures that second kind of wait: rank 0
 * sleeps WAIT_S seconds (standing for its wait on the DEM), then broadcasts one double; every
 * other rank is in MPI_Bcast meanwhile. Each rank prints one line
 * "rank R wall_s W cpu_s C" (C from getrusage, user + system) for bench/mpi_idle_wait.py.
 *
 * Usage: mpirun -np N mpi_idle_wait WAIT_S
 */
#include <mpi.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/resource.h>
#include <time.h>

static double cpu_seconds(void)
{
    struct rusage u;
    getrusage(RUSAGE_SELF, &u);
    return u.ru_utime.tv_sec + 1e-6 * u.ru_utime.tv_usec + u.ru_stime.tv_sec
        + 1e-6 * u.ru_stime.tv_usec;
}

static double wall_seconds(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(int argc, char **argv)
{
    MPI_Init(&argc, &argv);
    int rank;
    MPI_Comm_rank(MPI_COMM_WORLD, &rank);
    double wait_s = argc > 1 ? atof(argv[1]) : 3.0;
    double value = 0.0;
    MPI_Barrier(MPI_COMM_WORLD);
    double cpu0 = cpu_seconds(), wall0 = wall_seconds();
    if (rank == 0) {
        struct timespec t;
        t.tv_sec = (time_t)wait_s;
        t.tv_nsec = (long)((wait_s - (double)t.tv_sec) * 1e9);
        nanosleep(&t, NULL);
        value = 1.0;
    }
    MPI_Bcast(&value, 1, MPI_DOUBLE, 0, MPI_COMM_WORLD);
    double wall = wall_seconds() - wall0, cpu = cpu_seconds() - cpu0;
    printf("rank %d wall_s %.6f cpu_s %.6f\n", rank, wall, cpu);
    fflush(stdout);
    MPI_Finalize();
    return value == 1.0 ? 0 : 1;
}
