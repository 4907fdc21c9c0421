"""A gymnasium environment as an actor of an ACR learner (issue 20).

The actor speaks the learner's protocol (``protocol/CONTRACT.md``) over the same iceoryx2
services as the Rust actor: it reads the run description and the weights snapshots, runs the
latent policy and the decoder in numpy (the forward of ``protocol::snapshot``), steps ``N``
gymnasium environments in lockstep, and publishes one chunk transition per executed chunk and
one report per finished episode.

    python -m acr_actor --run-id RUN -n 2          # join a learner's run
    python -m acr_actor spec Pusher-v5             # the [gym] section for a learner config
    python -m acr_actor eval --env gym:Pusher-v5 --policy policy.safetensors

Modules: :mod:`acr_actor.wire` (the message types and names), :mod:`acr_actor.snapshot` (the
flat weights layout and its forward), :mod:`acr_actor.endpoint` (the iceoryx2 side),
:mod:`acr_actor.actor` (the stepping core and the process loop), :mod:`acr_actor.render` (videos of
evaluation episodes, headless), :mod:`acr_actor.cli`.
"""

__version__ = "0.1.0"
