//! Who may change the loop through the `control` service. iceoryx2 0.10 cannot give one
//! service other file modes than the rest (and needs `dev_permissions` for a second user to
//! use any service at all), so the check is the daemon's: every request carries the node id
//! of the client that sent it, iceoryx2 embeds the creating process's pid in that id, and
//! the kernel's `/proc/<pid>/status` gives that process's uid and groups. Read-only requests
//! (status, gain history, plugin list) are answered for anyone who can open the service;
//! requests that change something are answered only for the daemon's own user, root, the
//! users in `control.users` and the members of `control.groups` — or for anyone when
//! `control.allow = "anyone"`.
//!
//! This keeps lab members who may watch from changing gains; it is not a boundary against a
//! local user who writes forged request headers into the (world-writable) shared memory.

use poise_engine::config::{ControlAccess, ControlSection};
use poise_ipc::{ControlKind, ControlRequest};
use std::ffi::CString;

/// Who sent a request, as far as the process table tells.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sender {
    pub pid: u32,
    pub uid: u32,
    /// Real and supplementary group ids.
    pub gids: Vec<u32>,
}

impl Sender {
    /// The process `pid`'s real uid and its groups, from `/proc/<pid>/status`.
    pub fn of_pid(pid: u32) -> Result<Sender, String> {
        let text = std::fs::read_to_string(format!("/proc/{pid}/status"))
            .map_err(|e| format!("process {pid}: {e}"))?;
        parse_status(pid, &text)
    }
}

fn parse_status(pid: u32, text: &str) -> Result<Sender, String> {
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .map(|rest| {
                rest.split_whitespace()
                    .filter_map(|v| v.parse::<u32>().ok())
                    .collect::<Vec<_>>()
            })
            .ok_or_else(|| format!("process {pid}: no `{name}` line in /proc/{pid}/status"))
    };
    let uid = *field("Uid:")?
        .first()
        .ok_or_else(|| format!("process {pid}: empty Uid line"))?;
    let mut gids = field("Gid:")?.into_iter().take(1).collect::<Vec<_>>();
    gids.extend(field("Groups:").unwrap_or_default());
    Ok(Sender { pid, uid, gids })
}

/// The resolved permission policy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Access {
    anyone: bool,
    /// The daemon's own uid (always permitted).
    own_uid: u32,
    uids: Vec<u32>,
    gids: Vec<u32>,
    /// For log lines: the configured names.
    pub describe: String,
}

/// Does this request change the loop?
pub fn is_mutating(kind: u32) -> bool {
    !matches!(
        ControlKind::try_from(kind),
        Ok(ControlKind::Status | ControlKind::GainHistory | ControlKind::ListPlugins)
    )
}

impl Access {
    /// Resolve the configured user and group names; an unknown name is an error naming it.
    pub fn from_config(c: &ControlSection) -> Result<Access, String> {
        let mut uids = Vec::new();
        for u in &c.users {
            uids.push(uid_of(u)?.ok_or_else(|| format!("control.users: no such user `{u}`"))?);
        }
        let mut gids = Vec::new();
        for g in &c.groups {
            gids.push(gid_of(g)?.ok_or_else(|| format!("control.groups: no such group `{g}`"))?);
        }
        let describe = match c.allow {
            ControlAccess::Anyone => "anyone who can open the service".to_string(),
            ControlAccess::Listed => format!(
                "the daemon's user, root, users [{}], groups [{}]",
                c.users.join(", "),
                c.groups.join(", ")
            ),
        };
        // SAFETY: getuid cannot fail.
        let own_uid = unsafe { libc::getuid() };
        Ok(Access {
            anyone: c.allow == ControlAccess::Anyone,
            own_uid,
            uids,
            gids,
            describe,
        })
    }

    /// Whether `sender` may make a request that changes the loop.
    pub fn permits(&self, sender: &Sender) -> bool {
        self.anyone
            || sender.uid == 0
            || sender.uid == self.own_uid
            || self.uids.contains(&sender.uid)
            || sender.gids.iter().any(|g| self.gids.contains(g))
    }

    /// Check one request from the process `pid` (`None`: iceoryx2 could not tell).
    /// `Err` carries the reply's error text.
    pub fn check(&self, req: &ControlRequest, pid: Option<u32>) -> Result<(), String> {
        if self.anyone || !is_mutating(req.kind) {
            return Ok(());
        }
        let Some(pid) = pid else {
            return Err("permission denied: the sender's process cannot be identified".into());
        };
        let sender = Sender::of_pid(pid)
            .map_err(|e| format!("permission denied: cannot identify the sender ({e})"))?;
        if self.permits(&sender) {
            Ok(())
        } else {
            Err(format!(
                "permission denied: uid {} (pid {pid}) may watch but not control; permitted: {}",
                sender.uid, self.describe
            ))
        }
    }
}

/// Look a user name up in the passwd database (files, LDAP… whatever NSS says).
fn uid_of(name: &str) -> Result<Option<u32>, String> {
    let c = CString::new(name).map_err(|_| format!("user name {name:?} contains NUL"))?;
    let mut buf = vec![0 as libc::c_char; 16384];
    // SAFETY: zeroed passwd is a valid out-parameter; buf outlives the call.
    let mut pw: libc::passwd = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::passwd = std::ptr::null_mut();
    let rc =
        unsafe { libc::getpwnam_r(c.as_ptr(), &mut pw, buf.as_mut_ptr(), buf.len(), &mut out) };
    if rc != 0 {
        return Err(format!(
            "looking up user `{name}`: {}",
            std::io::Error::from_raw_os_error(rc)
        ));
    }
    Ok((!out.is_null()).then_some(pw.pw_uid))
}

fn gid_of(name: &str) -> Result<Option<u32>, String> {
    let c = CString::new(name).map_err(|_| format!("group name {name:?} contains NUL"))?;
    let mut buf = vec![0 as libc::c_char; 65536];
    // SAFETY: as in uid_of.
    let mut gr: libc::group = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::group = std::ptr::null_mut();
    let rc =
        unsafe { libc::getgrnam_r(c.as_ptr(), &mut gr, buf.as_mut_ptr(), buf.len(), &mut out) };
    if rc != 0 {
        return Err(format!(
            "looking up group `{name}`: {}",
            std::io::Error::from_raw_os_error(rc)
        ));
    }
    Ok((!out.is_null()).then_some(gr.gr_gid))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section(allow: ControlAccess, users: &[&str], groups: &[&str]) -> ControlSection {
        ControlSection {
            allow,
            users: users.iter().map(|s| s.to_string()).collect(),
            groups: groups.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn proc_status_gives_uid_and_groups() {
        let s = parse_status(
            9,
            "Name:\tx\nUid:\t1001\t1001\t1001\t1001\nGid:\t1002\t1002\t1002\t1002\nGroups:\t27 1002 1005 \n",
        )
        .unwrap();
        assert_eq!(s.uid, 1001);
        assert_eq!(s.gids, vec![1002, 27, 1002, 1005]);
        assert!(parse_status(9, "Name:\tx\n").unwrap_err().contains("Uid"));
        let me = Sender::of_pid(std::process::id()).unwrap();
        assert_eq!(me.uid, unsafe { libc::getuid() });
    }

    #[test]
    fn listed_access_permits_own_user_root_and_listed_groups_only() {
        let root_group = section(ControlAccess::Listed, &[], &["root"]);
        let a = Access::from_config(&root_group).unwrap();
        let stranger = Sender {
            pid: 1,
            uid: 54321,
            gids: vec![54321],
        };
        assert!(!a.permits(&stranger));
        assert!(a.permits(&Sender {
            gids: vec![54321, 0],
            ..stranger.clone()
        }));
        assert!(a.permits(&Sender {
            uid: 0,
            ..stranger.clone()
        }));
        let any = Access::from_config(&section(ControlAccess::Anyone, &[], &[])).unwrap();
        assert!(any.permits(&stranger));
        // Read-only kinds pass without a sender at all.
        let status = ControlRequest::new(ControlKind::Status);
        assert!(a.check(&status, None).is_ok());
        let set = ControlRequest::set_gains(&[1.0; 4], 0, false).unwrap();
        assert!(
            a.check(&set, None)
                .unwrap_err()
                .contains("permission denied")
        );
    }

    #[test]
    fn unknown_names_are_named() {
        let e = Access::from_config(&section(ControlAccess::Listed, &["no-such-user-x"], &[]))
            .unwrap_err();
        assert!(
            e.contains("control.users") && e.contains("no-such-user-x"),
            "{e}"
        );
        let e = Access::from_config(&section(ControlAccess::Listed, &[], &["no-such-group-x"]))
            .unwrap_err();
        assert!(
            e.contains("control.groups") && e.contains("no-such-group-x"),
            "{e}"
        );
    }
}
