//! Named scalars: how the algorithms and the representations report what one step did, so
//! that the service's metrics line and TensorBoard writer carry them without naming any field
//! of any algorithm or representation.
//!
//! A [`Scalar`] has two names: its key in `metrics.jsonl` (`losses/critic`) and its
//! TensorBoard tag (cleanrl's where cleanrl has one: `losses/qf_loss`). [`Means`] averages
//! scalars by key over the steps since the last metrics line; a key that no step reported in
//! the interval is absent from the line.

/// One value a step reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scalar {
    /// Its key in `metrics.jsonl`, e.g. `losses/critic`.
    pub key: &'static str,
    /// Its TensorBoard tag, e.g. `losses/qf_loss`.
    pub tag: &'static str,
    pub value: f32,
}

impl Scalar {
    /// A scalar whose TensorBoard tag is its key.
    pub const fn same_tag(key: &'static str, value: f32) -> Self {
        Self { key, tag: key, value }
    }
}

/// One averaged value of a metrics line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mean {
    pub key: &'static str,
    pub tag: &'static str,
    pub value: f64,
}

/// Sums and counts by key, in the order the keys first came.
#[derive(Clone, Debug, Default)]
pub struct Means {
    entries: Vec<(&'static str, &'static str, f64, u64)>,
}

impl Means {
    /// Adds one step's value of `s.key`.
    pub fn add(&mut self, s: Scalar) {
        match self.entries.iter_mut().find(|e| e.0 == s.key) {
            Some(e) => {
                e.2 += s.value as f64;
                e.3 += 1;
            }
            None => self.entries.push((s.key, s.tag, s.value as f64, 1)),
        }
    }

    /// The mean of each key added since the last call, in first-added order; starts over.
    pub fn take(&mut self) -> Vec<Mean> {
        self.entries.drain(..).map(|(key, tag, sum, n)| Mean { key, tag, value: sum / n as f64 }).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn means_are_per_key_over_the_steps_that_reported_it() {
        let mut m = Means::default();
        m.add(Scalar { key: "losses/critic", tag: "losses/qf_loss", value: 1.0 });
        m.add(Scalar::same_tag("losses/actor", -2.0));
        m.add(Scalar { key: "losses/critic", tag: "losses/qf_loss", value: 3.0 });
        let means = m.take();
        assert_eq!(
            means,
            [
                Mean { key: "losses/critic", tag: "losses/qf_loss", value: 2.0 },
                Mean { key: "losses/actor", tag: "losses/actor", value: -2.0 },
            ]
        );
        assert!(m.take().is_empty());
    }
}
