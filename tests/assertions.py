"""Assertions shared by the test modules: a user's mistake is one line on stderr."""

BOX = set("╭╮╰╯│─")  # tyro's help box: a usage error must not print it


def assert_one_error_line(rc, err, fragment):
    """Exit status 2 and stderr one ``error: ...`` line holding ``fragment``, no traceback."""
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("error: "), lines[0]
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err and not BOX & set(err), err
