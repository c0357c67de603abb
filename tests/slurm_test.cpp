// `make maps ENGINE=slurm` on a real single-node Slurm that the test starts
// itself (munged, slurmctld and slurmd as child processes, on a config in a
// temp dir): three small garage sessions, one with a truncated scan. The two
// good ones map exactly as ENGINE=local does, the broken one is reported with
// its file, and a rerun after deleting one stage's done-marker submits that
// stage and the stages after it, nothing else.
#include <gtest/gtest.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <netinet/in.h>
#include <unistd.h>

#include <fcntl.h>

#include <algorithm>
#include <chrono>
#include <map>
#include <fstream>
#include <iostream>
#include <random>
#include <regex>
#include <set>
#include <thread>

#include "pipeline/files.hpp"
#include "tests/testing.hpp"

extern char** environ;

namespace fs = std::filesystem;
using gs::testing::run;
using gs::testing::TempDir;

namespace {

const std::vector<std::string> kStages = {"simulate", "deskew", "odometry", "keyframe-export", "ground-fit", "associate",
                                          "optimize", "loop-close", "assemble-map", "evaluate", "report"};

bool on_path(const std::string& tool) { return run("command -v " + tool).exit_code == 0; }

// A free TCP port on localhost (the kernel's pick).
int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof(a);
  int port = 0;
  if (fd >= 0 && ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0)
    port = ntohs(a.sin_port);
  if (fd >= 0) ::close(fd);
  return port;
}

std::string tail_of(const fs::path& file) {
  const auto r = run("tail -n 5 " + file.string());
  return file.filename().string() + ": " + r.out;
}

// munged, slurmctld and slurmd on a one-node cluster in `dir`; stopped by
// their PIDs (jobs cancelled first) when it goes out of scope.
class MiniSlurm {
 public:
  explicit MiniSlurm(const fs::path& dir) : dir_(dir) {}
  ~MiniSlurm() { stop(); }

  // "" when the node is idle; otherwise why the cluster did not start.
  std::string start() {
    for (const auto& d : {"state", "spool", "log"}) fs::create_directories(dir_ / d);
    fs::permissions(dir_, fs::perms::owner_all | fs::perms::group_exec | fs::perms::others_exec);
    {
      std::random_device rd;
      std::ofstream key(dir_ / "munge.key", std::ios::binary);
      for (int i = 0; i < 1024; ++i) key.put(static_cast<char>(rd() & 0xff));
    }
    fs::permissions(dir_ / "munge.key", fs::perms::owner_read | fs::perms::owner_write);
    const fs::path socket = dir_ / "munge.sock";
    pids_.push_back(spawn({"munged", "-F", "-f", "--socket=" + socket.string(), "--key-file=" + (dir_ / "munge.key").string(),
                           "--pid-file=" + (dir_ / "munged.pid").string(), "--seed-file=" + (dir_ / "munge.seed").string(),
                           "--log-file=" + (dir_ / "log/munged.log").string()},
                          dir_ / "log/munged.out"));
    if (!wait_for([&] { return fs::exists(socket); }, 10)) return "munged did not start: " + tail_of(dir_ / "log/munged.out");

    char host[256] = {};
    ::gethostname(host, sizeof(host) - 1);
    const int ctld_port = free_port(), d_port = free_port();
    if (ctld_port == 0 || d_port == 0 || ctld_port == d_port) return "no free TCP port on localhost";
    const fs::path conf = dir_ / "slurm.conf";
    std::ofstream(conf) << "ClusterName=gstest\n"
                        << "SlurmctldHost=" << host << "(127.0.0.1)\n"
                        << "SlurmctldPort=" << ctld_port << "\nSlurmdPort=" << d_port << "\n"
                        << "SlurmUser=root\nSlurmdUser=root\n"
                        << "AuthType=auth/munge\nCredType=cred/munge\nAuthInfo=socket=" << socket.string() << "\n"
                        << "StateSaveLocation=" << (dir_ / "state").string() << "\n"
                        << "SlurmdSpoolDir=" << (dir_ / "spool").string() << "\n"
                        << "SlurmctldPidFile=" << (dir_ / "slurmctld.pid").string() << "\n"
                        << "SlurmdPidFile=" << (dir_ / "slurmd.pid").string() << "\n"
                        << "SlurmctldLogFile=" << (dir_ / "log/slurmctld.log").string() << "\n"
                        << "SlurmdLogFile=" << (dir_ / "log/slurmd.log").string() << "\n"
                        // No cgroups: processes tracked by their parent, tasks not bound.
                        << "ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n"
                        << "JobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n"
                        << "SelectType=select/cons_tres\nSelectTypeParameters=CR_Core_Memory\n"
                        << "SchedulerType=sched/builtin\nSchedulerParameters=sched_interval=1\nMpiDefault=none\nSwitchType=switch/none\n"
                        << "SlurmdParameters=config_overrides\nReturnToService=2\nMinJobAge=600\n"
                        << "NodeName=gsnode NodeHostname=" << host
                        << " NodeAddr=127.0.0.1 CPUs=2 RealMemory=8000 State=UNKNOWN\n"
                        << "PartitionName=gs Nodes=gsnode Default=YES MaxTime=INFINITE State=UP\n";
    ::setenv("SLURM_CONF", conf.string().c_str(), 1);
    for (const char* v : {"SBATCH_PARTITION", "SBATCH_ACCOUNT", "SBATCH_TIMELIMIT", "SLURM_JOB_ID"}) ::unsetenv(v);
    ::setenv("GS_SLURM_POLL_S", "1", 1);
    // One CPU a stage: two jobs at a time on the two CPUs (and the maps must
    // not depend on the stages' thread count).
    ::setenv("GS_SLURM_CPUS", "1", 1);
    ::setenv("GS_SLURM_PARTITION", "gs", 1);
    ::setenv("GS_SLURM_TIME", "10", 1);  // minutes: a hung stage ends the test
    pids_.push_back(spawn({"slurmctld", "-D", "-i", "-f", conf.string()}, dir_ / "log/slurmctld.out"));
    pids_.push_back(spawn({"slurmd", "-D", "-N", "gsnode", "-f", conf.string()}, dir_ / "log/slurmd.out"));
    if (!wait_for([] { return run("sinfo -h -n gsnode -o %t").out.find("idle") == 0; }, 60))
      return "the node did not come up idle within 60 s: sinfo says '" + run("sinfo -h -n gsnode -o %t").out + "'; " +
             tail_of(dir_ / "log/slurmctld.out") + tail_of(dir_ / "log/slurmd.out") + tail_of(dir_ / "log/slurmd.log");
    return "";
  }

  void stop() {
    if (pids_.size() == 3) {
      run("scancel --user=$(id -un)");
      wait_for([] { return run("squeue -h").out.empty(); }, 20);
    }
    for (auto it = pids_.rbegin(); it != pids_.rend(); ++it) {
      ::kill(*it, SIGTERM);
      int status = 0;
      bool gone = wait_for([&] { return ::waitpid(*it, &status, WNOHANG) == *it; }, 10);
      if (!gone) {
        ::kill(*it, SIGKILL);
        ::waitpid(*it, &status, 0);
      }
    }
    pids_.clear();
  }

 private:
  static pid_t spawn(const std::vector<std::string>& argv, const fs::path& log) {
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&fa, 1, 2);
    std::vector<char*> args;
    for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    pid_t pid = -1;
    if (posix_spawnp(&pid, args[0], &fa, nullptr, args.data(), environ) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&fa);
    return pid;
  }

  template <class Ready>
  static bool wait_for(Ready ready, int seconds) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(seconds);
    while (std::chrono::steady_clock::now() < end) {
      if (ready()) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(250));
    }
    return ready();
  }

  fs::path dir_;
  std::vector<pid_t> pids_;
};

// The jobs the last slurm-maps run submitted for a session (OUT/<session>/logs/jobs: "<stage> <job id>").
std::set<std::string> submitted(const fs::path& work) {
  std::set<std::string> stages;
  std::ifstream in(work / "logs" / "jobs");
  for (std::string stage, id; in >> stage >> id;) stages.insert(stage);
  return stages;
}

std::string make_maps(const fs::path& sessions, const fs::path& out, const std::string& engine, int* exit_code) {
  const auto start = std::chrono::steady_clock::now();
  const auto r = run("make --no-print-directory -C " + gs::testing::source_dir().string() + " -k -j2 maps-only ENGINE=" +
                     engine + " SESSIONS=" + sessions.string() + " OUT=" + out.string() +
                     " CONFIG=" + (sessions.parent_path() / "config.yaml").string() +
                     " BIN=" + gs::testing::bin("x").parent_path().string());
  *exit_code = r.exit_code;
  // For the record (not a check): how long the run took on this machine.
  std::cout << "make maps ENGINE=" << engine << " into " << out.filename().string() << ": "
            << std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() << " s\n";
  return r.out;
}

// The files the comparison covers: every trajectory and every map.
std::vector<fs::path> results(const fs::path& work) {
  std::vector<fs::path> files;
  for (const auto& e : fs::recursive_directory_iterator(work)) {
    const auto ext = e.path().extension();
    if (e.path().filename() == "trajectory.tum" || (e.path().parent_path().filename() == "assemble-map" &&
                                                    (ext == ".pcd" || ext == ".bt")))
      files.push_back(fs::relative(e.path(), work));
  }
  std::sort(files.begin(), files.end());
  return files;
}

void expect_same_results(const fs::path& local, const fs::path& slurm) {
  const auto files = results(local);
  EXPECT_GE(files.size(), 4u) << local;
  EXPECT_EQ(results(slurm), files) << slurm;
  for (const auto& f : files)
    EXPECT_TRUE(gs::read_file(local / f) == gs::read_file(slurm / f)) << f << " differs between ENGINE=local and slurm";
}

TEST(Slurm, MapsOnASingleNodeCluster) {
  for (const auto& s : kStages)
    if (!fs::exists(gs::testing::bin(s))) GTEST_SKIP() << "groundslam-" << s << " is not built";
  for (const char* tool : {"munged", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo", "scontrol", "scancel"})
    if (!on_path(tool))
      GTEST_SKIP() << tool << " is not installed (scripts/install-deps installs slurm-wlm and munge)";
  if (::geteuid() != 0) GTEST_SKIP() << "slurmd must run as root to start jobs; this test runs as uid " << ::geteuid();

  TempDir dir;
  MiniSlurm slurm(dir / "slurm");
  if (const std::string why = slurm.start(); !why.empty()) GTEST_SKIP() << "Slurm could not start here: " << why;

  // Four small garage sessions: c has a scan of NaNs, which passes the
  // pre-flight and stops c's odometry job; d a truncated scan, which the
  // pre-flight stops on the submit host, before any job. 110 scans of a
  // third of the firings: the route's first floor is found from about 100
  // scans on (the ground is seen from 6.7 m ahead, and the route starts by
  // a ramp); the coarse map keeps assemble-map quick.
  const fs::path sessions = dir / "sessions";
  for (const auto& [name, seed] : std::vector<std::pair<std::string, int>>{{"a", 1}, {"b", 2}, {"c", 3}, {"d", 4}}) {
    const auto r = run(gs::testing::bin("simulate").string() + " --preset garage-small --seed " + std::to_string(seed) +
                       " --set trajectory.max_scans=110 --set sensor.columns=300 --log-level warn --out " +
                       (sessions / name).string());
    ASSERT_EQ(r.exit_code, 0) << r.out;
  }
  const fs::path broken_scan = sessions / "c" / "lidar" / "000012.pcd";
  std::string bytes = gs::read_file(broken_scan);
  const size_t data = bytes.find("DATA binary\n") + 12;
  ASSERT_LT(data, bytes.size()) << broken_scan;
  std::fill(bytes.begin() + long(data), bytes.end(), '\xff');  // every float a NaN, the size unchanged
  std::ofstream(broken_scan, std::ios::binary) << bytes;
  const fs::path truncated_scan = sessions / "d" / "lidar" / "000012.pcd";
  ASSERT_TRUE(fs::exists(truncated_scan));
  fs::resize_file(truncated_scan, fs::file_size(truncated_scan) / 2);
  std::ofstream(dir / "config.yaml") << "assemble-map:\n  voxel_m: 0.2\n  octree_resolution_m: 0.4\n  max_ray_m: 15.0\n";

  int local_rc = 0, slurm_rc = 0;
  const std::string local = make_maps(sessions, dir / "local", "local", &local_rc);
  EXPECT_NE(local_rc, 0) << local;
  const std::string first = make_maps(sessions, dir / "slurm-out", "slurm", &slurm_rc);
  EXPECT_NE(slurm_rc, 0) << first;  // c and d failed
  EXPECT_NE(first.find("  a: ok"), std::string::npos) << first;
  EXPECT_NE(first.find("  b: ok"), std::string::npos) << first;
  EXPECT_NE(first.find("ATE"), std::string::npos) << first;
  const std::regex c_failed("  c: FAILED \\(exit [0-9]+, [0-9]+ s\\) in [a-z-]+: [^\n]*" + broken_scan.string() +
                            "[^\n]*\\[" + (dir / "slurm-out" / "c" / "logs").string() + "/[a-z-]+\\.log\\]");
  EXPECT_TRUE(std::regex_search(first, c_failed)) << first;
  const std::regex d_failed("  d: FAILED \\(exit 3, [0-9]+ s\\) in pre-flight: [^\n]*" + truncated_scan.string() +
                            "[^\n]*\\[" + (dir / "slurm-out" / "d" / "logs" / "plan.log").string() + "\\]");
  EXPECT_TRUE(std::regex_search(first, d_failed)) << first;
  EXPECT_TRUE(submitted(dir / "slurm-out" / "d").empty()) << first;
  for (const char* s : {"a", "b"}) {
    EXPECT_TRUE(submitted(dir / "slurm-out" / s).count("assemble-map-floor")) << s;  // the floors as an array
    EXPECT_TRUE(fs::exists(dir / "slurm-out" / s / "logs" / "report.log")) << s;
    expect_same_results(dir / "local" / s, dir / "slurm-out" / s);
  }

  // A rerun after optimize's done-marker is gone: optimize and what reads it.
  fs::remove(dir / "slurm-out" / "a" / "optimize" / "qa.json");
  const std::string again = make_maps(sessions, dir / "slurm-out", "slurm", &slurm_rc);
  EXPECT_TRUE(submitted(dir / "slurm-out" / "b").empty()) << again;
  EXPECT_NE(again.find("groundslam: b: up to date"), std::string::npos) << again;
  EXPECT_EQ(submitted(dir / "slurm-out" / "a"), (std::set<std::string>{"optimize", "loop-close", "calibrate", "assemble-map-floors",
                                                   "assemble-map-floor", "assemble-map", "evaluate", "report"}))
      << again;
  EXPECT_NE(again.find("  a: ok"), std::string::npos) << again;
  // c is not done: submitted again, from the stage that failed on.
  EXPECT_FALSE(submitted(dir / "slurm-out" / "c").count("deskew")) << again;
  EXPECT_TRUE(submitted(dir / "slurm-out" / "c").count("odometry")) << again;
  EXPECT_TRUE(submitted(dir / "slurm-out" / "d").empty()) << again;  // the pre-flight stops it again
  EXPECT_NE(again.find("groundslam: d: not submitted"), std::string::npos) << again;
  // The names squeue shows: gs:<session>:<stage>.
  std::ifstream jobs(dir / "slurm-out" / "a" / "logs" / "jobs");
  std::string stage, id;
  ASSERT_TRUE(jobs >> stage >> id);
  const std::string job = run("scontrol show job " + id).out;
  EXPECT_NE(job.find("JobName=gs:a:" + stage), std::string::npos) << job;
  EXPECT_NE(job.find("Partition=gs "), std::string::npos) << job;  // GS_SLURM_PARTITION
  EXPECT_NE(job.find("TimeLimit=00:10:00"), std::string::npos) << job;  // GS_SLURM_TIME
  EXPECT_NE(job.find("NumCPUs=1 "), std::string::npos) << job;  // GS_SLURM_CPUS
  expect_same_results(dir / "local" / "a", dir / "slurm-out" / "a");
}

}  // namespace
