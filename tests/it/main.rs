//! One integration-test binary: the CLI on small synthetic and real data.
mod bunny;
mod cli;
mod hardening;
mod quality;
mod support;
