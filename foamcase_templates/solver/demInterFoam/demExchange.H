/*---------------------------------------------------------------------------*\
    gravelfoam: demExchange

Description
    File-based exchange between demInterFoam and the DEM, one message per
    macro step and direction in exchangeDir: the solver writes to_dem (U, p,
    gradp, alpha.water, and in resolved mode solidForcing [, forceDensity]),
    the DEM writes to_fluid (alphaSolid, Us, Ksl).  A message is the channel's
    data file fields.bin (float64, rewritten in place) and a JSON header
    written last, deleted by the reader as its receipt; a named pipe wakes the
    reader.

    The protocol: docs/exchange_protocol.md (gravelfoam repository)

\*---------------------------------------------------------------------------*/

#ifndef demExchange_H
#define demExchange_H

#include "fileName.H"
#include "scalarField.H"
#include "vectorField.H"
#include "HashTable.H"
#include "wordList.H"

#include <string>
#include <utility>
#include <vector>
#include <sys/types.h>

namespace Foam
{

//- A message received from the DEM side
struct demMessage
{
    label step = -1;
    scalar time = 0;
    scalar endTime = 0;
    bool stop = false;
    //- Write the time folder at endTime ("write": true in the header)
    bool write = false;
    scalarField alphaSolid;
    vectorField Us;
    scalarField Ksl;
};


class demExchange
{
    //- Folder with to_fluid/ and to_dem/
    fileName dir_;

    //- Seconds to wait for a message before giving up
    scalar timeout_;

    //- Number of cells of the (undecomposed) mesh
    label nCells_;

    //- Parent process id at start (dead-peer detection)
    pid_t parentPid_;

    //- The DEM's process id from GRAVELFOAM_DEM_PID when GRAVELFOAM_DEM_HOST names this
    //  host (under mpirun the parent is mpirun, not the DEM), else -1
    pid_t demPid_;

    //- Wake-up pipes of to_fluid (read) and to_dem (written); -1 if unavailable
    int wakeIn_;
    int wakeOut_;

    fileName msgPath(const word& side, const word& name, label step, const word& ext) const;

    //- The data file of a channel: <dir>/<side>/fields.bin
    fileName dataPath(const word& side) const;

    //- Write the chunks (pointer, number of doubles) one after another over the
    //  start of path, then cut it to their size
    void writeBinary
    (
        const fileName& path,
        const std::vector<std::pair<const double*, size_t>>& chunks
    ) const;

    std::vector<double> readBinary(const fileName& path, size_t n) const;

    //- Latest step number with a header in to_fluid, -1 if none
    label latestHeader() const;

    //- False once the parent process or the DEM process is gone
    bool demAlive() const;

public:

    demExchange(const fileName& dir, scalar timeout, label nCells);

    ~demExchange();

    demExchange(const demExchange&) = delete;
    void operator=(const demExchange&) = delete;

    const fileName& dir() const { return dir_; }

    //- Write fluid fields of macro step n to to_dem (header last)
    void write
    (
        label step,
        scalar time,
        const HashTable<const scalarField*>& scalars,
        const HashTable<const vectorField*>& vectors,
        const wordList& order
    ) const;

    //- Wait for, read and delete the to_fluid message of macro step n
    demMessage read(label step) const;
};

} // End namespace Foam

#endif
