//! The learner service (issue 7): not built yet.
use std::path::PathBuf;
pub fn run(_config: crate::config::LearnerConfig, _run_dir: PathBuf) -> anyhow::Result<()> {
    anyhow::bail!("the training service is not built yet; use --check to validate a config")
}
