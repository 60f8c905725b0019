//! Test hooks that make a long job fail at a chosen point (an export that
//! stops after N files, a training run that dies after N batches, a TUI
//! that panics on a key), so the tests can show that such a failure loses
//! nothing. They read environment variables only in a build with the
//! `fault-hooks` cargo feature (`scripts/test.sh` turns it on); in any other
//! build every hook reads as unset.

/// The hook variable `var`'s value, when this build has the hooks and it is set.
#[cfg(feature = "fault-hooks")]
pub fn setting(var: &str) -> Option<String> {
    std::env::var(var).ok()
}

/// The hook variable `var`'s value: never, in a build without the hooks.
#[cfg(not(feature = "fault-hooks"))]
pub fn setting(_var: &str) -> Option<String> {
    None
}

#[cfg(test)]
mod tests {
    #[test]
    fn hooks_read_the_environment_only_with_the_feature() {
        // A name no other test sets; set once here, before any read.
        let var = "FACEREEL_FAULT_HOOK_SELF_TEST";
        std::env::set_var(var, "3");
        let got = super::setting(var);
        if cfg!(feature = "fault-hooks") {
            assert_eq!(got.as_deref(), Some("3"));
        } else {
            assert_eq!(got, None);
        }
        assert_eq!(super::setting("FACEREEL_FAULT_HOOK_NEVER_SET"), None);
    }
}
