//! One integration-test binary: the CLI on small synthetic and real data.
mod bunny;
mod cli;
mod quality;
mod support;
