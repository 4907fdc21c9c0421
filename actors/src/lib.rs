//! ACR actors: the nine MuJoCo tasks of the paper, and (later) the actor process that runs
//! them under the latent policy and streams chunk transitions to the learner.
