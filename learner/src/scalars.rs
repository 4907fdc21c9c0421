//! Named scalars: how the algorithms and the representations report what one step did, so
//! that the service's metrics line and TensorBoard writer carry them without naming any field
//! of any algorithm or representation.
//!
//! A [`Scalar`] has one name, the same in `metrics.jsonl`, TensorBoard and `acr-grid plot`
//! (cleanrl's where cleanrl has one: `losses/qf_loss`; `docs/metrics.md` lists them all).
//! [`Means`] averages scalars by name over the steps since the last metrics line; a name that
//! no step reported in the interval is absent from the line.

/// One value a step reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scalar {
    /// Its name, e.g. `losses/qf_loss`: its key in `metrics.jsonl` and its TensorBoard tag.
    pub key: &'static str,
    pub value: f32,
}

impl Scalar {
    pub const fn new(key: &'static str, value: f32) -> Self {
        Self { key, value }
    }
}

/// One averaged value of a metrics line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mean {
    pub key: &'static str,
    pub value: f64,
}

/// Sums and counts by key, in the order the keys first came.
#[derive(Clone, Debug, Default)]
pub struct Means {
    entries: Vec<(&'static str, f64, u64)>,
}

impl Means {
    /// Adds one step's value of `s.key`.
    pub fn add(&mut self, s: Scalar) {
        match self.entries.iter_mut().find(|e| e.0 == s.key) {
            Some(e) => {
                e.1 += s.value as f64;
                e.2 += 1;
            }
            None => self.entries.push((s.key, s.value as f64, 1)),
        }
    }

    /// The mean of each key added since the last call, in first-added order; starts over.
    pub fn take(&mut self) -> Vec<Mean> {
        self.entries.drain(..).map(|(key, sum, n)| Mean { key, value: sum / n as f64 }).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn means_are_per_key_over_the_steps_that_reported_it() {
        let mut m = Means::default();
        m.add(Scalar::new("losses/qf_loss", 1.0));
        m.add(Scalar::new("losses/actor_loss", -2.0));
        m.add(Scalar::new("losses/qf_loss", 3.0));
        let means = m.take();
        assert_eq!(
            means,
            [
                Mean { key: "losses/qf_loss", value: 2.0 },
                Mean { key: "losses/actor_loss", value: -2.0 },
            ]
        );
        assert!(m.take().is_empty());
    }
}
