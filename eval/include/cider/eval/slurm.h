#pragma once
// Slurm submission of a `cider run` or `cider sweep` with its long stages sharded
// (docs/pipeline.md). Six jobs, each starting once the one before finished without error
// (sbatch --dependency=afterok, cancelled when it cannot be met):
//
//   render     array of N tasks   cider ... --until render --shard $SLURM_ARRAY_TASK_ID/N
//   resample   one task           cider ... --until resample   (merges the render; calibrates, resamples)
//   fit        array of N tasks   cider ... --until fit --shard $SLURM_ARRAY_TASK_ID/N
//   fit-merge  one task           cider ... --until fit
//   eval       array of N tasks   cider ... --until eval --shard $SLURM_ARRAY_TASK_ID/N
//   report     one task           cider ...                    (merges the evaluations; the report)
//
// The job scripts and submit.sh (which submits them in order) are written to OUT/slurm/, each
// task's log goes to OUT/slurm/logs/. The same commands run anywhere without Slurm, e.g.
// with GNU parallel or xargs on one machine (docs/pipeline.md).
#include <string>
#include <vector>

#include "cider/rig.h"

namespace cider::eval {

struct SlurmOptions {
  int shards = 1;       // tasks per array (N)
  int cpus = 2;         // per task: --cpus-per-task, and the command's --threads
  int mem_mb = 0;       // per task (--mem); > 0
  std::string time_limit, partition;   // --time, --partition (empty: the cluster's default)
  std::vector<std::string> sbatch_args;  // more sbatch options for every job, e.g. --account=X
  bool wait = false;    // the last job submitted with --wait: submit returns when all finished
};

struct SlurmJob {
  std::string name;   // render, resample, fit, fit-merge, eval, report
  int tasks = 0;      // array size; 0: a single task
  std::string script; // the job script's text
};

struct SlurmPlan {
  std::string dir;  // OUT/slurm
  std::vector<SlurmJob> jobs;
  std::string submit;  // submit.sh's text
};

// The jobs for `command` (the subcommand and its arguments, without --until, --shard,
// --threads and the --slurm options: strip_slurm_args), run by `cider_exe` from `workdir`
// with output folder `out_dir`. Throws cider::Error on options that cannot work.
SlurmPlan plan_slurm(const std::string& cider_exe, const std::vector<std::string>& command, const std::string& out_dir,
                     const std::string& workdir, const SlurmOptions& o);

// Writes the plan's scripts and submit.sh into plan.dir (checked atomic writes).
void write_slurm(const SlurmPlan& plan);

// Runs plan.dir/submit.sh (sbatch from PATH); returns its exit status. The job ids go to
// plan.dir/jobs.txt.
int submit_slurm(const SlurmPlan& plan);

// Memory to request per task for a rig, MB: 1 GiB for the process, the scene and its Embree
// scene, plus eight times one view's images (lamps x width x height x RGB float): the renderer's
// images and their encoding, or the evaluation's re-renders of up to six texel maps. Samples
// files of very many texels need more (resample and fit hold theirs whole): --slurm-mem.
int estimate_task_memory_mb(const Rig& rig);

// `args` without --until, --shard, --threads and every --slurm* option (with their values,
// in both the "--opt value" and "--opt=value" forms).
std::vector<std::string> strip_slurm_args(const std::vector<std::string>& args);

// A word quoted for a POSIX shell.
std::string shell_quote(const std::string& word);

}  // namespace cider::eval
