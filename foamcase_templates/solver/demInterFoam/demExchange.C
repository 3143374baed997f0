/*---------------------------------------------------------------------------*\
    gravelfoam: demExchange -- protocol: docs/exchange_protocol.md
\*---------------------------------------------------------------------------*/

#include "demExchange.H"
#include "error.H"
#include "OSspecific.H"

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <thread>
#include <dirent.h>
#include <fcntl.h>
#include <poll.h>
#include <sys/stat.h>
#include <unistd.h>

namespace Foam
{

namespace
{

std::string stepTag(label step)
{
    std::ostringstream os;
    os << std::setw(8) << std::setfill('0') << step;
    return os.str();
}

// Value text after "key": in a flat JSON object (numbers or strings)
bool jsonValue(const std::string& text, const std::string& key, std::string& value)
{
    const std::string quoted = "\"" + key + "\"";
    std::string::size_type pos = text.find(quoted);
    if (pos == std::string::npos) return false;
    pos = text.find(':', pos + quoted.size());
    if (pos == std::string::npos) return false;
    ++pos;
    while (pos < text.size() && std::isspace(static_cast<unsigned char>(text[pos]))) ++pos;
    if (pos < text.size() && text[pos] == '"')
    {
        const std::string::size_type end = text.find('"', pos + 1);
        if (end == std::string::npos) return false;
        value = text.substr(pos + 1, end - pos - 1);
        return true;
    }
    std::string::size_type end = text.find_first_of(",}", pos);
    if (end == std::string::npos) return false;
    value = text.substr(pos, end - pos);
    while (!value.empty() && std::isspace(static_cast<unsigned char>(value.back())))
    {
        value.pop_back();
    }
    return true;
}

double jsonNumber(const std::string& text, const std::string& key, const fileName& path)
{
    std::string value;
    if (!jsonValue(text, key, value))
    {
        FatalErrorInFunction
            << "demExchange: key \"" << key.c_str() << "\" missing in " << path
            << exit(FatalError);
    }
    char* end = nullptr;
    const double x = std::strtod(value.c_str(), &end);
    if (end == value.c_str())
    {
        FatalErrorInFunction
            << "demExchange: key \"" << key.c_str() << "\" in " << path
            << " is not a number: " << value.c_str() << exit(FatalError);
    }
    return x;
}

// The wake-up pipe <folder>/wake.fifo, made if missing and opened read-write and
// non-blocking (never blocks, and keeps the pipe's buffer while the peer has not opened it);
// -1 if it cannot be made or the name is not a pipe (the reader then only polls)
int openWakePipe(const fileName& folder)
{
    const fileName path(folder/"wake.fifo");
    if (::mkfifo(path.c_str(), 0600) != 0 && errno != EEXIST) return -1;
    struct stat st;
    if (::lstat(path.c_str(), &st) != 0 || !S_ISFIFO(st.st_mode)) return -1;
    return ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
}

void drainWakePipe(int fd)
{
    if (fd < 0) return;
    char buf[4096];
    while (::read(fd, buf, sizeof(buf)) > 0) {}
}

} // End anonymous namespace


demExchange::demExchange(const fileName& dir, scalar timeout, label nCells)
:
    dir_(dir),
    timeout_(timeout),
    nCells_(nCells),
    parentPid_(::getppid()),
    demPid_(-1),
    wakeIn_(-1),
    wakeOut_(-1)
{
    const char* pidText = std::getenv("GRAVELFOAM_DEM_PID");
    const char* hostText = std::getenv("GRAVELFOAM_DEM_HOST");
    char host[256] = {0};
    if
    (
        pidText && hostText && ::gethostname(host, sizeof(host) - 1) == 0
     && std::strcmp(host, hostText) == 0
    )
    {
        demPid_ = pid_t(std::atol(pidText));
    }
    mkDir(dir_/"to_fluid");
    mkDir(dir_/"to_dem");
    wakeIn_ = openWakePipe(dir_/"to_fluid");
    wakeOut_ = openWakePipe(dir_/"to_dem");
}


demExchange::~demExchange()
{
    if (wakeIn_ >= 0) ::close(wakeIn_);
    if (wakeOut_ >= 0) ::close(wakeOut_);
}


fileName demExchange::msgPath
(
    const word& side, const word& name, label step, const word& ext
) const
{
    return dir_/side/(name + "." + stepTag(step) + "." + ext);
}


fileName demExchange::dataPath(const word& side) const
{
    return dir_/side/"fields.bin";
}


void demExchange::writeBinary
(
    const fileName& path, const std::vector<std::pair<const double*, size_t>>& chunks
) const
{
    // rewritten in place (the reader has taken the last message: its header is gone), then
    // cut to this message's size; x86-64 and aarch64 are little-endian, as required
    const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
    bool ok = fd >= 0;
    off_t offset = 0;
    for (const auto& chunk : chunks)
    {
        const char* p = reinterpret_cast<const char*>(chunk.first);
        size_t left = chunk.second*sizeof(double);
        while (ok && left > 0)
        {
            const ssize_t n = ::pwrite(fd, p, left, offset);
            if (n <= 0) { ok = false; break; }
            p += n;
            left -= size_t(n);
            offset += n;
        }
    }
    ok = ok && ::ftruncate(fd, offset) == 0;
    if (fd >= 0 && ::close(fd) != 0) ok = false;
    if (!ok)
    {
        FatalErrorInFunction
            << "demExchange: cannot write " << path << ": " << std::strerror(errno)
            << exit(FatalError);
    }
}


std::vector<double> demExchange::readBinary(const fileName& path, size_t n) const
{
    std::ifstream is(path.c_str(), std::ios::binary | std::ios::ate);
    if (!is)
    {
        FatalErrorInFunction
            << "demExchange: missing field file " << path << exit(FatalError);
    }
    const std::streamoff size = is.tellg();
    if (size != std::streamoff(n*sizeof(double)))
    {
        FatalErrorInFunction
            << "demExchange: " << path << " has " << label(size) << " bytes, expected "
            << label(n*sizeof(double)) << " (" << label(n) << " float64)"
            << exit(FatalError);
    }
    std::vector<double> data(n);
    is.seekg(0);
    is.read(reinterpret_cast<char*>(data.data()), std::streamsize(size));
    return data;
}


bool demExchange::demAlive() const
{
    if (::getppid() != parentPid_) return false;
    return demPid_ <= 0 || ::kill(demPid_, 0) == 0 || errno != ESRCH;
}


label demExchange::latestHeader() const
{
    label latest = -1;
    const fileName folder(dir_/"to_fluid");
    DIR* d = ::opendir(folder.c_str());
    if (!d) return latest;
    while (dirent* e = ::readdir(d))
    {
        const std::string name(e->d_name);
        if (name.size() == 18 && name.compare(0, 5, "step.") == 0
         && name.compare(13, 5, ".json") == 0)
        {
            latest = max(latest, label(std::atol(name.substr(5, 8).c_str())));
        }
    }
    ::closedir(d);
    return latest;
}


void demExchange::write
(
    label step,
    scalar time,
    const HashTable<const scalarField*>& scalars,
    const HashTable<const vectorField*>& vectors,
    const wordList& order
) const
{
    std::ostringstream json;
    json << std::setprecision(17);
    json << "{\"step\": " << step << ", \"time\": " << time
         << ", \"n_cells\": " << nCells_ << ", \"fields\": {";
    bool first = true;
    std::vector<std::pair<const double*, size_t>> chunks;
    for (const word& name : order)
    {
        json << (first ? "" : ", ") << "\"" << name.c_str() << "\": ";
        first = false;
        if (scalars.found(name))
        {
            const scalarField& f = *scalars[name];
            chunks.emplace_back(f.cdata(), size_t(f.size()));
            json << "[" << nCells_ << "]";
        }
        else
        {
            const vectorField& f = *vectors[name];
            chunks.emplace_back(reinterpret_cast<const double*>(f.cdata()), 3*size_t(f.size()));
            json << "[" << nCells_ << ", 3]";
        }
    }
    // the channel's one data file, the fields in the header's order, rewritten in place:
    // first wait (0.1 ms looks) until the DEM has taken the last message (its header is its
    // receipt; a pipelined DEM reads it a little after sending its next message)
    const fileName last(msgPath("to_dem", "step", step - 1, "json"));
    const auto start = std::chrono::steady_clock::now();
    while (step > 0 && isFile(last, false, false))
    {
        const double waited = std::chrono::duration<double>
        (
            std::chrono::steady_clock::now() - start
        ).count();
        if (!demAlive() || waited > timeout_)
        {
            FatalErrorInFunction
                << "demExchange: step " << step - 1 << " in " << dir_/"to_dem"
                << " was not taken within " << timeout_ << " s (or the DEM died); the data"
                << " file is rewritten in place" << exit(FatalError);
        }
        std::this_thread::sleep_for(std::chrono::microseconds(100));
    }
    writeBinary(dataPath("to_dem"), chunks);
    json << "}, \"command\": \"advance\"}\n";

    const fileName header(msgPath("to_dem", "step", step, "json"));
    const fileName tmp(header + ".tmp");
    {
        std::ofstream os(tmp.c_str(), std::ios::trunc);
        os << json.str();
    }
    if (std::rename(tmp.c_str(), header.c_str()) != 0)
    {
        FatalErrorInFunction
            << "demExchange: cannot write " << header << exit(FatalError);
    }
    if (wakeOut_ >= 0)
    {
        const char byte = 1;
        // a full pipe holds wakes enough: EAGAIN is not an error here
        if (::write(wakeOut_, &byte, 1) < 0) {}
    }
}


demMessage demExchange::read(label step) const
{
    const fileName header(msgPath("to_fluid", "step", step, "json"));
    const auto start = std::chrono::steady_clock::now();
    double sleepMs = 1.0;  // ms

    // wakes of earlier messages are spent before each look, so none is lost between the
    // look and the wait
    drainWakePipe(wakeIn_);
    while (!isFile(header, false, false))
    {
        const double waited = std::chrono::duration<double>
        (
            std::chrono::steady_clock::now() - start
        ).count();
        if (!demAlive())
        {
            FatalErrorInFunction
                << "demExchange: the DEM (parent process " << label(parentPid_)
                << ", DEM process " << label(demPid_) << ") died while waiting for step "
                << step << " in " << dir_/"to_fluid" << exit(FatalError);
        }
        const label latest = latestHeader();
        if (latest > step)
        {
            FatalErrorInFunction
                << "demExchange: out-of-order message: expected step " << step
                << ", found step " << latest << " in " << dir_/"to_fluid"
                << exit(FatalError);
        }
        if (waited > timeout_)
        {
            FatalErrorInFunction
                << "demExchange: nothing arrived for step " << step << " within "
                << timeout_ << " s (exchangeTimeout) in " << dir_/"to_fluid"
                << exit(FatalError);
        }
        // poll every tenth of the time waited so far (1-50 ms): a message is seen at most
        // 10 % + 1 ms late, where doubling the interval could oversleep a whole wait
        sleepMs = min(50.0, max(1.0, 100.0*waited));
        if (wakeIn_ >= 0)
        {
            struct pollfd pfd;
            pfd.fd = wakeIn_;
            pfd.events = POLLIN;
            pfd.revents = 0;
            ::poll(&pfd, 1, int(std::ceil(sleepMs)));
            drainWakePipe(wakeIn_);
        }
        else
        {
            std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(sleepMs));
        }
    }

    std::string text;
    {
        std::ifstream is(header.c_str());
        std::ostringstream ss;
        ss << is.rdbuf();
        text = ss.str();
    }

    demMessage msg;
    msg.step = label(jsonNumber(text, "step", header));
    if (msg.step != step)
    {
        FatalErrorInFunction
            << "demExchange: expected step " << step << ", found step " << msg.step
            << " in " << header << exit(FatalError);
    }
    const label n = label(jsonNumber(text, "n_cells", header));
    if (n != nCells_)
    {
        FatalErrorInFunction
            << "demExchange: n_cells " << n << " in " << header << " but the mesh has "
            << nCells_ << " cells" << exit(FatalError);
    }
    msg.time = jsonNumber(text, "time", header);
    std::string command("advance");
    jsonValue(text, "command", command);
    msg.stop = (command == "stop");
    std::string writeFlag;
    msg.write = jsonValue(text, "write", writeFlag) && writeFlag == "true";
    if (!msg.stop && command != "advance")
    {
        FatalErrorInFunction
            << "demExchange: unknown command \"" << command.c_str() << "\" in " << header
            << exit(FatalError);
    }

    if (!msg.stop)
    {
        msg.endTime = jsonNumber(text, "end_time", header);
        const size_t nc = size_t(nCells_);

        // the fields in the channel's order (alphaSolid, Us, Ksl), checked in the header
        const std::string::size_type f0 = text.find("\"fields\"");
        const std::string::size_type fa = text.find("\"alphaSolid\"", f0);
        const std::string::size_type fu = text.find("\"Us\"", f0);
        const std::string::size_type fk = text.find("\"Ksl\"", f0);
        if
        (
            f0 == std::string::npos || fa == std::string::npos || fu == std::string::npos
         || fk == std::string::npos || !(fa < fu && fu < fk)
        )
        {
            FatalErrorInFunction
                << "demExchange: " << header << " does not list the fields alphaSolid, Us, Ksl"
                << " in this order" << exit(FatalError);
        }
        const std::vector<double> data(readBinary(dataPath("to_fluid"), 5*nc));
        const double* a = data.data();
        const double* u = a + nc;
        const double* k = u + 3*nc;

        msg.alphaSolid.setSize(nCells_);
        msg.Us.setSize(nCells_);
        msg.Ksl.setSize(nCells_);
        for (label i = 0; i < nCells_; ++i)
        {
            msg.alphaSolid[i] = a[i];
            msg.Us[i] = vector(u[3*i], u[3*i + 1], u[3*i + 2]);
            msg.Ksl[i] = k[i];
        }
    }

    // Delete the header: the receipt that lets the DEM rewrite the data file
    ::unlink(header.c_str());

    return msg;
}

} // End namespace Foam
