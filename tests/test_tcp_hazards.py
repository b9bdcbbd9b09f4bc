"""The vendor server's hazards (PROTOCOL.md §8) against the TCP suite: each hazard's case passes
on the clean reference and fails, naming what went wrong, on the fault that builds the hazard
in; liveness after a case turns a dead server into a failure, not a pass; the reference closes
out a request that never ends; a profile declares the commands a module leaves unanswered."""
import socket
import time

import pytest

from tetra_conformance.conformance.case import FAIL, PASS
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.conformance.runner import cases_for, open_target, run_cases
from tetra_conformance.spec import default_profile
from tetra_conformance.spec.profile import Profile, ProfileError, _merge

PROFILE = default_profile()

# fault -> (the cases that must fail with it, words their detail must hold)
HAZARDS = {
    "token-table-16": (["TCP-TOK-001", "TCP-TOK-002"], ["stopped answering on this connection", "cut"]),
    "lenient-len": (["TCP-LEN-002", "TCP-LEN-003", "TCP-LEN-004"], ["expected NAK"] * 3),
    "accept-sleep": (["TCP-CON-001"], ["new connection"]),
    "leak-connections": (["TCP-CON-001"], ["new connection"]),
    "null-param-crash": (["TCP-DOC-003@manual"], ["crashed: SIGSEGV; Fatal Python error: Segmentation "
                                                  "fault at tcp_server.py"]),
    "overflow-4096": (["TCP-BIG-001"], ["crashed: SIGSEGV; Fatal Python error: Segmentation fault at "
                                        "tcp_server.py"]),
    "odom-variants-swapped": (["TCP-ODOM-VAR"], ["variant"]),
    "unknown-silent": (["TCP-UNK-001", "TCP-JOG-UNK@manual"], ["expected NAK", "expected NAK"]),
    "one-read-one-request": (["TCP-SPL-003"], ["each segment was read as a request of its own"]),
}


def run(ids, faults=(), revision="manual", profile=PROFILE):
    cases = [c for c in cases_for("tcp", profile, revision) if c.id in ids]
    assert {c.id for c in cases} == set(ids)
    with open_target("tcp", "reference", profile, revision, faults) as (ctx, server):
        results, _ = run_cases(ctx, cases, server, revision)
    return {r.case.id: r for r in results}


def never_failed(r):
    """Passed, or not judged: every try failed only while the host stalled our module (on a
    busy machine a correct module starved of CPU answers 1,200 connections late; the suite
    then says so rather than blame it, as it does for a user)."""
    return r.verdict == PASS or r.not_judged


@pytest.mark.parametrize("fault", sorted(HAZARDS))
def test_each_hazard_case_passes_clean_and_fails_on_its_fault(fault):
    ids, words = HAZARDS[fault]
    clean = run(ids)
    assert all(never_failed(r) for r in clean.values()), {i: r.detail for i, r in clean.items()}
    bad = run(ids, [fault])
    for i, w in zip(ids, words):
        assert bad[i].verdict == FAIL and bad[i].case.level == "MUST", (i, bad[i].detail)
        assert w in bad[i].detail, (i, bad[i].detail)


def test_a_short_doc_request_that_kills_the_server_fails_its_case_and_the_rest_are_judged():
    # the old suite sent DOC with one parameter, got silence from a dead server, and passed it;
    # later, the cases after it failed as "unreachable": now the module is started again
    r = run(["TCP-DOC-001@manual", "TCP-DOC-003@manual", "TCP-NAK-001"], ["null-param-crash"])
    assert r["TCP-DOC-001@manual"].verdict == PASS   # two parameters: DOC answers nothing, alive
    died = r["TCP-DOC-003@manual"]
    assert died.verdict == FAIL and died.death.how == "crashed" and died.death.restarted
    assert died.death.report.function == "_null_param_read"
    assert "the server stopped answering after this request" in died.detail   # what the case saw
    assert r["TCP-NAK-001"].verdict == PASS and r["TCP-NAK-001"].death is None


def test_commands_a_revision_lacks_are_unknown_commands_not_silent_passes():
    ids = [c.id for c in cases_for("tcp", PROFILE, "manual") if c.id.endswith("-UNK@manual")]
    assert sorted(ids) == ["TCP-JOG-UNK@manual", "TCP-LDL-UNK@manual", "TCP-MDL-UNK@manual",
                           "TCP-MM-UNK@manual"]
    assert not [c for c in cases_for("tcp", PROFILE, "2024-01-25") if c.id.endswith("-UNK")]


def _profile(**tcp):
    return Profile(_merge(PROFILE.data, {"tcp": tcp}), "test profile")


def test_a_profile_declares_commands_the_module_does_not_answer():
    silent = _profile(silent=["NAV"])
    cases = {c.id: c for c in cases_for("tcp", silent, "manual")}
    with open_target("tcp", "reference", silent, "manual") as (ctx, server):
        results, _ = run_cases(ctx, [cases["TCP-NAV-001"]], server, "manual")
    # our module answers NAV: against a profile that says it does not, that is a failure
    assert results[0].verdict == FAIL and "declared silent by the profile" in results[0].detail
    with pytest.raises(ProfileError, match="silent"):
        _profile(silent="NAV")
    with pytest.raises(ProfileError, match="unknown_command"):
        _profile(unknown_command="0x31")


def test_an_unknown_command_answered_by_silence_passes_when_the_profile_says_silence():
    quiet = _profile(unknown_command="silence")
    r = run(["TCP-UNK-001"], ["unknown-silent"], profile=quiet)
    assert r["TCP-UNK-001"].verdict == PASS, r["TCP-UNK-001"].detail


@pytest.mark.parametrize("request_,why", [(b"DS,2,1,STATUS,YY", "its LEN says where XX belongs"),
                                          (b"DS,2,1,STATUS,", "a quiet gap")])
def test_the_reference_closes_out_a_request_that_never_ends_with_nak(request_, why):
    _, addr, stop = start_tcp_thread(quiet=True)
    try:
        s = socket.create_connection(addr, timeout=2)
        t0 = time.monotonic()
        s.sendall(request_)
        assert s.recv(16) == b"NAK", why
        assert time.monotonic() - t0 < 1.0   # within the profile's request timeout
        s.sendall(b"DS,2,1,STATUS,XX")      # and the connection serves on
        assert s.recv(64).startswith(b"DS,6,STATUS,")
        s.close()
    finally:
        stop()
