//! `bkd-buckets`: the planning states of BucketKD's M1 (BPFD,
//! `reference/method.md`): what the scene says ([`facts::SceneFacts`]),
//! bucket specs and labels, and the variational information bottleneck.

pub mod facts;
