#include "cider/eval/slurm.h"

#include <sys/stat.h>
#include <sys/wait.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>

#include "cider/error.h"
#include "cider/files.h"

namespace cider::eval {
namespace fs = std::filesystem;

std::string shell_quote(const std::string& word) {
  if (!word.empty() && word.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-./=:,+@%") ==
                           std::string::npos)
    return word;
  std::string q = "'";
  for (char c : word) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

int estimate_task_memory_mb(const Rig& rig) {
  const double view_mb = double(rig.lamps_per_view()) * rig.intrinsics.width * rig.intrinsics.height * 12 / (1 << 20);
  return 1024 + int(std::ceil(8 * view_mb));
}

std::vector<std::string> strip_slurm_args(const std::vector<std::string>& args) {
  static const std::vector<std::string> kValued = {"--until", "--shard", "--threads", "--slurm", "--slurm-cpus",
                                                   "--slurm-mem", "--slurm-time", "--slurm-partition",
                                                   "--slurm-sbatch-arg"};
  static const std::vector<std::string> kFlags = {"--slurm-dry-run", "--slurm-wait"};
  std::vector<std::string> kept;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const std::string name = a.substr(0, a.find('='));
    const bool valued = std::find(kValued.begin(), kValued.end(), name) != kValued.end();
    if (std::find(kFlags.begin(), kFlags.end(), a) != kFlags.end()) continue;
    if (valued) {
      if (a.find('=') == std::string::npos) ++i;  // "--opt value"
      continue;
    }
    kept.push_back(a);
  }
  return kept;
}

namespace {

std::string header(const std::string& name, int tasks, const std::string& log_dir, const std::string& workdir,
                   const SlurmOptions& o) {
  std::string h = "#!/bin/bash\n";
  h += "#SBATCH --job-name=cider-" + name + "\n";
  if (tasks > 0) h += "#SBATCH --array=0-" + std::to_string(tasks - 1) + "\n";
  h += "#SBATCH --ntasks=1\n#SBATCH --cpus-per-task=" + std::to_string(o.cpus) + "\n";
  h += "#SBATCH --mem=" + std::to_string(o.mem_mb) + "M\n";
  h += "#SBATCH --chdir=" + shell_quote(workdir) + "\n";
  h += "#SBATCH --output=" + shell_quote(log_dir + "/" + name + (tasks > 0 ? "_%A_%a.log" : "_%j.log")) + "\n";
  if (!o.time_limit.empty()) h += "#SBATCH --time=" + shell_quote(o.time_limit) + "\n";
  if (!o.partition.empty()) h += "#SBATCH --partition=" + shell_quote(o.partition) + "\n";
  for (const std::string& a : o.sbatch_args) h += "#SBATCH " + a + "\n";
  return h + "set -euo pipefail\n";
}

}  // namespace

SlurmPlan plan_slurm(const std::string& cider_exe, const std::vector<std::string>& command, const std::string& out_dir,
                     const std::string& workdir, const SlurmOptions& o) {
  if (o.shards < 1 || o.shards > 1000)
    throw Error("--slurm", std::to_string(o.shards) + " shards: must be 1 to 1000 (Slurm's default MaxArraySize is 1001)");
  if (o.cpus < 1) throw Error("--slurm-cpus", "must be at least 1");
  if (o.mem_mb < 1) throw Error("--slurm-mem", "must be a positive number of MB");
  if (command.empty()) throw Error("--slurm", "no command to submit");
  for (const std::string& a : o.sbatch_args)
    if (a.rfind("--", 0) != 0 || a.find('\n') != std::string::npos)
      throw Error("--slurm-sbatch-arg", "\"" + a + "\" is not one sbatch option (--name=value)");
  SlurmPlan plan;
  plan.dir = (fs::absolute(out_dir) / "slurm").string();
  const std::string logs = plan.dir + "/logs";
  std::string base = shell_quote(cider_exe) + " --threads " + std::to_string(o.cpus);
  for (const std::string& a : command) {
    base += ' ';
    base += shell_quote(a);
  }
  const std::string n = std::to_string(o.shards);
  struct Step {
    const char* name;
    bool array;
    const char* until;
  };
  const Step steps[] = {{"render", true, "render"}, {"resample", false, "resample"}, {"fit", true, "fit"},
                        {"fit-merge", false, "fit"}, {"eval", true, "eval"},         {"report", false, nullptr}};
  for (const Step& s : steps) {
    SlurmJob j;
    j.name = s.name;
    j.tasks = s.array ? o.shards : 0;
    j.script = header(s.name, j.tasks, logs, workdir, o) + "exec " + base;
    if (s.until) j.script += std::string(" --until ") + s.until;
    if (s.array) j.script += " --shard \"${SLURM_ARRAY_TASK_ID}/" + n + "\"";
    j.script += "\n";
    plan.jobs.push_back(std::move(j));
  }
  std::string sub =
      "#!/bin/bash\n"
      "# Submits the jobs in order, each once the one before finished without error; a job whose\n"
      "# predecessor failed is cancelled (--kill-on-invalid-dep). Job ids go to jobs.txt.\n"
      "set -euo pipefail\ncd \"$(dirname \"$0\")\"\nmkdir -p logs\n: > jobs.txt\nprev=\"\"\n"
      "submit() {  # name [sbatch options]\n"
      "  local name=$1; shift\n"
      "  local dep=()\n"
      "  [ -n \"$prev\" ] && dep=(--dependency=afterok:\"$prev\" --kill-on-invalid-dep=yes)\n"
      "  local id\n"
      "  id=$(sbatch --parsable \"${dep[@]}\" \"$@\" \"$name.sbatch\")\n"
      "  id=${id%%;*}\n"
      "  echo \"$name $id\" >> jobs.txt\n"
      "  echo \"submitted $name: job $id\"\n"
      "  prev=$id\n"
      "}\n";
  for (size_t i = 0; i < plan.jobs.size(); ++i) {
    const bool last = i + 1 == plan.jobs.size();
    sub += "submit " + plan.jobs[i].name + (last && o.wait ? " --wait" : "") + "\n";
  }
  plan.submit = sub;
  return plan;
}

void write_slurm(const SlurmPlan& plan) {
  fs::create_directories(fs::path(plan.dir) / "logs");
  for (const SlurmJob& j : plan.jobs) write_file_atomic((fs::path(plan.dir) / (j.name + ".sbatch")).string(), j.script);
  const std::string submit = (fs::path(plan.dir) / "submit.sh").string();
  write_file_atomic(submit, plan.submit);
  if (::chmod(submit.c_str(), 0755) != 0) throw Error(submit, "cannot make it executable");
}

int submit_slurm(const SlurmPlan& plan) {
  const std::string cmd = shell_quote((fs::path(plan.dir) / "submit.sh").string());
  const int status = std::system(cmd.c_str());
  if (status == -1) throw Error(plan.dir, "cannot run submit.sh");
  return WIFEXITED(status) ? WEXITSTATUS(status) : 1;
}

}  // namespace cider::eval
