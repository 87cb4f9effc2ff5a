//! One integration-test binary: the CLI on small synthetic and real data, and the parsers
//! on hostile input (`parsers`: fuzz corpus replay, absurd sizes, PLY round trips).
mod bunny;
mod cli;
mod formats;
mod hardening;
mod interscan;
mod other_tools;
mod parsers;
mod poses;
mod quality;
mod report_html;
mod shards;
mod support;
mod tiles;
