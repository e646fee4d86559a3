"""The viewer page in a real browser (issue 6): headless Chromium against a live ``serve()`` with one worker.

The page is loaded from the server, the case study is picked from the examples and submitted, the test waits
for the plan to be drawn (live progress arrives over the job's Server-Sent Events), moves the time slider
with the mouse-free paths a person has (typing a value, the arrow, Home and End keys, the step buttons) and
checks the DOM against the plan the API returns: where every agent is at t, who helps whom, which visits
and collaboration rings are highlighted, and that the dots drawn on the map sit on the right nodes. The
screenshot is saved to ``test-artifacts/viewer.png``.

Expectations come from the plan of this run, not from a stored one: the case study has several optimal
plans (either ground agent may be carried first), and any of them must be shown right.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import pytest

from planner.problem import load_problem
from tests.browser.conftest import ARTIFACTS, Tab
from tests.conftest import EXAMPLES
from tests.service.conftest import Server, finished, long_problem, start_server, tiny_problem, wait_for

if TYPE_CHECKING:
    from playwright.sync_api import Page

pytestmark = pytest.mark.timeout(180)

CASE_STUDY = "case_study_3_agents"
SOLVE_TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    started = start_server(tmp_path_factory.mktemp("browser"), workers=1)
    yield started
    started.stop()


def expect_text(page: Page, selector: str, text: str | re.Pattern[str]) -> None:
    from playwright.sync_api import expect

    expect(page.locator(selector)).to_have_text(text)


def submit_example(page: Page, name: str) -> str:
    """Pick an example by its label, submit it, wait for the plan to be drawn; the job's id."""
    from playwright.sync_api import expect

    picker = page.get_by_label("Start from an example")
    expect(picker.locator(f"option[value='{name}']")).to_have_count(1)
    picker.select_option(name)
    problem = page.get_by_label("Problem JSON")
    expect(problem).to_have_value(re.compile('"agents"'))
    assert json.loads(problem.input_value()) == json.loads((EXAMPLES / f"{name}.json").read_text())
    page.get_by_role("button", name="Submit").click()
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=SOLVE_TIMEOUT_MS)
    expect(page.locator("#plan-svg svg")).to_have_count(1)
    job_id = page.locator("#job-title").get_attribute("title")
    assert job_id
    return job_id


def shown_positions(page: Page) -> dict[str, str]:
    rows = page.locator("#positions-body tr")
    return {
        str(rows.nth(i).get_attribute("data-agent")): rows.nth(i).locator("td.node").inner_text()
        for i in range(rows.count())
    }


def shown_assists(page: Page) -> set[tuple[str, str, str]]:
    items = page.locator("#assists-now li[data-helped]")
    return {
        (
            str(items.nth(i).get_attribute("data-helped")),
            str(items.nth(i).get_attribute("data-helpers")),
            items.nth(i).locator("code").inner_text(),
        )
        for i in range(items.count())
    }


def svg_state(page: Page) -> dict[str, Any]:
    """What the inlined picture highlights, and where each agent's dot is relative to its visit box."""
    script = """() => {
      const svg = document.querySelector('#plan-svg svg');
      const now = [...svg.querySelectorAll('g.visit.is-now')].map(g => [g.dataset.agent, g.dataset.node]);
      const rings = [...svg.querySelectorAll('g.assist.is-now')].map(g => g.dataset.node);
      const dots = {};
      for (const marker of svg.querySelectorAll('g.now-marker')) {
        const m = /translate\\(([-\\d.]+),([-\\d.]+)\\)/.exec(marker.getAttribute('transform') || '');
        dots[marker.dataset.agent] = m ? [Number(m[1]), Number(m[2])] : null;
      }
      const boxes = {};
      for (const g of svg.querySelectorAll('g.visit')) {
        const b = g.getBBox();
        boxes[g.dataset.agent + '@' + g.dataset.node] = [b.x + b.width / 2, b.y + b.height / 2, b.width];
      }
      return {now, rings, dots, boxes};
    }"""
    state: dict[str, Any] = page.evaluate(script)
    return state


def covered_times(page: Page) -> list[str]:
    """The visits' time texts under a dot: where the point at a text's centre belongs to a now marker.

    Each text is scrolled into view first (hit testing sees only the viewport), after the dots' move
    (a 0.2 s transition) has ended."""
    page.wait_for_timeout(300)
    script = """() => {
      const covered = [];
      for (const text of document.querySelectorAll('#plan-svg svg text.visit-time')) {
        text.scrollIntoView({block: 'center', inline: 'center'});
        const r = text.getBoundingClientRect();
        const hit = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
        if (hit && hit.closest('g.now-marker')) {
          covered.push(`${text.dataset.agent} at ${text.dataset.node}: ${text.textContent}`);
        }
      }
      return covered;
    }"""
    covered: list[str] = page.evaluate(script)
    return covered


def check_time(page: Page, plan: dict[str, Any], t: int) -> None:
    """The page at time t shows the plan's positions and assists at t, in the table and on the map."""
    expect_text(page, "#time-value", f"t = {t}")
    assert page.locator("#time").get_attribute("aria-valuetext") == f"t = {t}"
    expected = {agent["id"]: agent["trajectory"][t] for agent in plan["agents"]}
    assert shown_positions(page) == expected
    assists = {
        (agent["id"], " ".join(assist["helpers"]), assist["cat"])
        for agent in plan["agents"]
        for assist in agent["assists"]
        if assist["time"] == t
    }
    assert shown_assists(page) == assists
    if not assists:
        expect_text(page, "#assists-now li", f"Nobody at t = {t}.")
    state = svg_state(page)
    assert sorted(map(tuple, state["now"])) == sorted(expected.items())
    rings = {agent["trajectory"][t] for agent in plan["agents"] for a in agent["assists"] if a["time"] == t}
    assert set(state["rings"]) == rings
    for agent_id, node in expected.items():
        x, y = state["dots"][agent_id]
        box_x, box_y, box_width = state["boxes"][f"{agent_id}@{node}"]
        # The dot sits in the agent's node: no farther from the node's visit box than the box is wide.
        assert abs(x - box_x) < box_width and abs(y - box_y) < box_width, (agent_id, node, t)
    # A dot does not hide the time text of the visit it sits in, nor another agent's there.
    assert covered_times(page) == [], t


def test_submit_the_case_study_and_step_through_its_plan(server: Server, tab: Tab) -> None:
    from playwright.sync_api import expect

    page = tab.page
    page.goto(server.url + "/")
    expect(page).to_have_title("catplan viewer")
    job_id = submit_example(page, CASE_STUDY)
    with server.client() as client:
        plan: dict[str, Any] = client.get(f"/v1/jobs/{job_id}/plan").json()
    horizon = load_problem(json.loads((EXAMPLES / f"{CASE_STUDY}.json").read_text())).horizon
    assert plan["horizon"] == horizon == 10

    # Progress arrived over the event stream; the final numbers are the plan's.
    expect_text(page, "#p-objective", str(plan["objective"]))
    expect(page.locator("#event-log li[data-type='end']")).to_have_count(1)
    expect(page.locator(f"#jobs-body tr[data-job='{job_id}'] .badge")).to_have_text("succeeded")
    rows = page.locator("#results-body tr")
    expect(rows).to_have_count(len(plan["agents"]))

    slider = page.get_by_role("slider", name=re.compile("Time step"))
    assert slider.get_attribute("min") == "0" and slider.get_attribute("max") == str(horizon)
    check_time(page, plan, 0)

    # The first collaboration: the carrier and the carried agent are shown on one node, the assist listed.
    first = min(
        ((a["time"], agent["id"], a) for agent in plan["agents"] for a in agent["assists"]),
        key=lambda item: item[0],
    )
    t_assist, helped, assist = first
    slider.fill(str(t_assist))
    check_time(page, plan, t_assist)
    positions = shown_positions(page)
    assert {positions[h] for h in assist["helpers"]} == {positions[helped]}
    assert "carry" in assist["cat"] and assist["helpers"] == ["aerial1"]
    expect(page.locator(f"#assists-now li[data-helped='{helped}']")).to_contain_text(
        f"aerial1 helps {helped}"
    )

    # Keyboard: the slider takes Home, End and the arrow keys; the step buttons work too.
    slider.focus()
    page.keyboard.press("End")
    check_time(page, plan, horizon)
    page.keyboard.press("ArrowLeft")
    check_time(page, plan, horizon - 1)
    page.keyboard.press("Home")
    check_time(page, plan, 0)
    page.keyboard.press("ArrowRight")
    check_time(page, plan, 1)
    page.get_by_role("button", name="Next time step").click()
    check_time(page, plan, 2)
    page.get_by_role("button", name="Previous time step").click()
    check_time(page, plan, 1)
    slider.fill(str(horizon // 2))
    check_time(page, plan, horizon // 2)

    # Play steps on by itself to T_p, then stops.
    slider.fill(str(horizon - 2))
    play = page.get_by_role("button", name="Play")
    play.click()
    expect(page.locator("#t-play")).to_have_attribute("aria-pressed", "true")
    expect(page.locator("#time-value")).to_have_text(f"t = {horizon}", timeout=5_000)
    expect(page.locator("#t-play")).to_have_attribute("aria-pressed", "false", timeout=5_000)
    check_time(page, plan, horizon)

    # The links open the plan as JSON and as SVG.
    json_link, svg_link = (
        page.get_by_role("link", name="Plan JSON"),
        page.get_by_role("link", name="Plan SVG"),
    )
    assert str(json_link.get_attribute("href")).endswith(f"/v1/jobs/{job_id}/plan")
    assert str(svg_link.get_attribute("href")).endswith(f"/v1/jobs/{job_id}/plan.svg")
    as_json = page.request.get(str(json_link.get_attribute("href")))
    assert as_json.ok and as_json.headers["content-type"] == "application/json"
    assert as_json.json() == plan
    as_svg = page.request.get(str(svg_link.get_attribute("href")))
    assert as_svg.ok and as_svg.headers["content-type"] == "image/svg+xml"
    assert ET.fromstring(as_svg.text()).tag == "{http://www.w3.org/2000/svg}svg"

    slider.fill(str(t_assist))
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "viewer.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 20_000
    assert tab.problems == []  # no script error, no refused resource, no CSP violation


def test_a_bad_submission_shows_the_problem_readably(server: Server, tab: Tab) -> None:
    from playwright.sync_api import expect

    page = tab.page
    page.goto(server.url + "/")
    with server.client() as client:
        jobs_before = len(client.get("/v1/jobs", params={"limit": 200}).json()["items"])
    problem = page.get_by_label("Problem JSON")
    alert = page.locator("#submit-error")
    expect(alert).to_have_attribute("role", "alert")
    submit = page.get_by_role("button", name="Submit")

    malformed = '{"environment": }'
    problem.fill(malformed)
    submit.click()
    expect(alert).to_contain_text("The request body is not valid JSON")
    expect(alert).to_contain_text("HTTP 400")
    # The position the server reports is shown, and the cursor is put there.
    where = malformed.index("}")
    expect(alert.locator("li.issue")).to_contain_text(f"(at character {where})")
    assert page.evaluate("() => document.getElementById('problem').selectionStart") == where

    bad = json.loads((EXAMPLES / f"{CASE_STUDY}.json").read_text())
    bad["agents"][0]["task"] = "F[0,6] (<Scenic> & "
    bad["agents"][1]["start"] = "9,9"
    problem.fill(json.dumps(bad, indent=2))
    submit.click()
    expect(alert).to_contain_text("The request is invalid")
    issues = alert.locator("li.issue")
    expect(issues).to_have_count(2)
    expect(issues.nth(0).locator("code")).to_have_text("agents[0].task")
    expect(issues.nth(0).locator("pre.snippet")).to_have_text(re.compile(r"F\[0,6\] \(<Scenic> & \n\s+\^"))
    expect(issues.nth(1)).to_contain_text("agents[1].start")
    expect(issues.nth(1)).to_contain_text("unknown node '9,9'")

    problem.fill("")
    submit.click()
    expect(alert).to_contain_text("Nothing to submit")
    with server.client() as client:
        assert len(client.get("/v1/jobs", params={"limit": 200}).json()["items"]) == jobs_before

    # The list refreshes by itself: a job another client submits shows up, and choosing it shows its plan.
    with server.client() as client:
        other = client.post("/v1/jobs", json=tiny_problem(7)).json()["id"]
    page.get_by_role("button", name=f"View job {other}").click()
    expect(page.locator("#job-title")).to_have_attribute("title", other)
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=SOLVE_TIMEOUT_MS)
    expect(page.locator("#positions-body tr")).to_have_count(1)
    expect(page.locator("#jobs-body tr[aria-current='true']")).to_have_attribute("data-job", other)
    assert tab.unexpected_problems() == []


def test_with_a_token_the_page_asks_for_it_and_then_works(tab: Tab, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    locked = start_server(tmp_path / "locked", workers=1, token="browser-s3cret")
    try:
        page = tab.page
        page.goto(locked.url + "/")  # the page itself needs no token
        expect(page.locator("#submit-error")).to_contain_text("HTTP 401")
        expect(page.locator("#token-box")).to_have_attribute("open", "")
        token = page.get_by_label("Bearer token")
        token.fill("browser-s3cret")
        token.press("Enter")
        expect(page.locator("#submit-error")).to_be_hidden()
        expect(page.locator("#token-box")).not_to_have_attribute("open", "")
        # With a token the events are read through fetch (EventSource cannot send it): the plan still comes.
        job_id = submit_example(page, CASE_STUDY)
        with locked.client() as client:
            plan = client.get(f"/v1/jobs/{job_id}/plan").json()
        page.get_by_role("slider", name=re.compile("Time step")).fill("3")
        check_time(page, plan, 3)
        assert httpx.get(f"{locked.url}/v1/jobs/{job_id}/plan").status_code == 401
        assert tab.unexpected_problems() == []
    finally:
        locked.stop()


def test_the_bridge_shows_its_team_task_and_the_inspection_before_the_crossing(
    server: Server, tab: Tab
) -> None:
    """Team tasks (docs/design.md §10.4): the viewer lists the team task with its witness and highlights the
    inspection at its time step; the rover is on the bridge only after it."""
    from playwright.sync_api import expect

    page = tab.page
    page.goto(server.url + "/")
    job_id = submit_example(page, "bridge_inspection")
    with server.client() as client:
        plan: dict[str, Any] = client.get(f"/v1/jobs/{job_id}/plan").json()
    (task,) = plan["team_tasks"]
    (witness,) = task["witness"]
    expect(page.locator("#team")).to_be_visible()
    item = page.locator("#team-tasks li[data-task='inspect-first']")
    expect(item).to_contain_text("✓ satisfied (+50)")
    entry = item.locator("li[data-time]")
    expect(entry).to_have_text(f"t = {witness['time']}: count(inspect @ Bridge) >= 1 at bridge by drone")
    expect(entry).not_to_have_class(re.compile("is-now"))
    page.get_by_role("slider", name=re.compile("Time step")).fill(str(witness["time"]))
    expect(entry).to_have_class(re.compile("is-now"))
    check_time(page, plan, witness["time"])
    rover = next(a for a in plan["agents"] if a["id"] == "rover")
    assert rover["trajectory"].index("bridge") > witness["time"]
    assert tab.problems == []


def test_a_replan_shows_its_executed_prefix_and_links_to_its_parent(server: Server, tab: Tab) -> None:
    """A replanned job (issue 14): its parent linked, the parent's replans listed, the executed prefix
    (plan.executed_until) dashed over the paths, its visits faded, its times struck and marked executed."""
    from playwright.sync_api import expect

    problem = json.loads((EXAMPLES / f"{CASE_STUDY}.json").read_text())
    with server.client() as client:
        parent = client.post("/v1/jobs", params={"wait": 30}, json=problem).json()
        assert parent["status"] == "succeeded", parent
        child = client.post(
            f"/v1/jobs/{parent['id']}/replan", params={"wait": 30}, json={"observation": {"time": 3}}
        ).json()
        assert child["status"] == "succeeded", child
        plan: dict[str, Any] = client.get(f"/v1/jobs/{child['id']}/plan").json()
    assert plan["executed_until"] == 3

    page = tab.page
    page.goto(f"{server.url}/#job={child['id']}")
    expect(page.locator("#plan-svg svg")).to_have_count(1, timeout=SOLVE_TIMEOUT_MS)
    expect(page.locator("#job-parent")).to_be_visible()
    expect(page.locator("#parent-link")).to_have_attribute("data-job", parent["id"])
    expect(page.locator("#executed-note")).to_contain_text("Times 0 to t = 3 were executed")
    moving = [a for a in plan["agents"] if len(set(a["trajectory"][:4])) > 1]
    expect(page.locator("path.executed-prefix")).to_have_count(len(moving))
    struck = page.locator("#time-ticks span.executed")
    expect(struck).to_have_count(4)  # t = 0..3 of a horizon of 10 (one tick each)
    # Visits wholly within the prefix are faded; one reaching past it is not.
    faded = page.locator("g.visit.executed")
    assert faded.count() > 0
    for i in range(faded.count()):
        times = str(faded.nth(i).get_attribute("data-times"))
        assert all(int(t) <= 3 for part in times.split(",") for t in part.split("-")), times
    slider = page.get_by_role("slider", name=re.compile("Time step"))
    slider.fill("2")
    expect(page.locator("#positions-body tr.executed")).to_have_count(len(plan["agents"]))
    expect(page.locator("#positions-body tr").first).to_contain_text("(executed)")
    slider.fill("5")
    expect(page.locator("#positions-body tr.executed")).to_have_count(0)
    check_time(page, plan, 5)

    # The parent link shows the parent, which lists this replan.
    page.locator("#parent-link").click()
    expect(page.locator("#job-title")).to_have_attribute("title", parent["id"])
    expect(page.locator("#job-status")).to_have_text("succeeded")
    expect(page.locator(f"#replans-list a[data-job='{child['id']}']")).to_have_count(1)
    expect(page.locator("#job-parent")).to_be_hidden()
    expect(page.locator("#plan-svg svg")).to_have_count(1)
    expect(page.locator("#executed-note")).to_be_hidden()
    expect(page.locator("path.executed-prefix")).to_have_count(0)

    # The address follows the page and the page the address: Back returns to the replan, Forward to the
    # parent, an address typed into the tab shows its job, and one without a job shows none.
    assert page.url.endswith(f"#job={parent['id']}")
    page.go_back()
    expect(page.locator("#job-title")).to_have_attribute("title", child["id"])
    expect(page.locator("#executed-note")).to_be_visible()
    page.go_forward()
    expect(page.locator("#job-title")).to_have_attribute("title", parent["id"])
    page.goto(f"{server.url}/#job={child['id']}")
    expect(page.locator("#job-title")).to_have_attribute("title", child["id"])
    expect(page.locator("#executed-note")).to_contain_text("Times 0 to t = 3 were executed")
    page.goto(f"{server.url}/#")
    expect(page.locator("#job-empty")).to_be_visible()
    expect(page.locator("#job-view")).to_be_hidden()
    page.go_back()
    expect(page.locator("#job-title")).to_have_attribute("title", child["id"])
    assert tab.unexpected_problems() == []


def test_a_jobs_warnings_are_shown_with_their_paths(server: Server, tab: Tab) -> None:
    """Warnings (legal but suspicious input) are on the job: the page lists them, and a job without any shows
    no warnings box."""
    from playwright.sync_api import expect

    problem = tiny_problem(3)
    problem["agents"][0]["task"] = "F[0,2] <Scenic>"  # no node carries Scenic
    with server.client() as client:
        warned = client.post("/v1/jobs", params={"wait": 30}, json=problem).json()
        plain = client.post("/v1/jobs", params={"wait": 30}, json=tiny_problem(4)).json()
    (warning,) = warned["warnings"]
    assert warning["path"] == "agents[0].task" and "Scenic" in warning["message"]
    assert plain["warnings"] == []

    page = tab.page
    page.goto(f"{server.url}/#job={warned['id']}")
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=SOLVE_TIMEOUT_MS)
    items = page.locator("#job-warnings li")
    expect(items).to_have_count(1)
    expect(items.first.locator("code")).to_have_text("agents[0].task")
    expect(items.first).to_contain_text(warning["message"])
    page.goto(f"{server.url}/#job={plain['id']}")
    expect(page.locator("#job-title")).to_have_attribute("title", plain["id"])
    expect(page.locator("#job-status")).to_have_text("succeeded", timeout=SOLVE_TIMEOUT_MS)
    expect(page.locator("#job-warnings")).to_be_hidden()
    assert tab.unexpected_problems() == []


def test_a_departed_and_a_joined_agent_are_shown_nowhere_while_absent(server: Server, tab: Tab) -> None:
    """A replan where ground2 leaves at t = 4 and ground9 arrives at t = 4 (docs/design.md §9): the plan pads
    their trajectories where they are absent, and the page showed them standing there (ground2 "stays" at
    its last node to T_p, ground9 "start (executed)" at t = 0)."""
    from playwright.sync_api import expect

    problem = json.loads((EXAMPLES / f"{CASE_STUDY}.json").read_text())
    joined = {"id": "ground9", "capabilities": ["wheels"], "start": "3,3", "task": "F[0,10] <Goal>"}
    with server.client() as client:
        parent = client.post("/v1/jobs", params={"wait": 30}, json=problem).json()
        assert parent["status"] == "succeeded", parent
        body = {"observation": {"time": 4, "departed": ["ground2"], "joined": [joined]}}
        child = client.post(f"/v1/jobs/{parent['id']}/replan", params={"wait": 30}, json=body).json()
        assert child["status"] == "succeeded", child
        plan: dict[str, Any] = client.get(f"/v1/jobs/{child['id']}/plan").json()
    trajectories = {agent["id"]: agent["trajectory"] for agent in plan["agents"]}

    page = tab.page
    page.goto(f"{server.url}/#job={child['id']}")
    expect(page.locator("#plan-svg svg")).to_have_count(1, timeout=SOLVE_TIMEOUT_MS)
    slider = page.get_by_role("slider", name=re.compile("Time step"))

    def row(agent: str) -> Any:
        return page.locator(f"#positions-body tr[data-agent='{agent}']")

    def marker_shown(agent: str) -> bool:
        shown: bool = page.evaluate(
            "(id) => { const m = document.querySelector(`g.now-marker[data-agent='${id}']`);"
            " return !!m && m.getAttribute('display') !== 'none'; }",
            agent,
        )
        return shown

    slider.fill("2")
    expect(row("ground9").locator("td.node")).to_have_text("—")
    expect(row("ground9")).to_contain_text("joins at t = 4")
    expect(row("ground2").locator("td.node")).to_have_text(trajectories["ground2"][2])
    assert not marker_shown("ground9") and marker_shown("ground2")
    slider.fill("4")
    expect(row("ground9").locator("td.node")).to_have_text("3,3")
    expect(row("ground9")).to_contain_text("joins")
    expect(row("ground2").locator("td.node")).to_have_text(trajectories["ground2"][4])
    assert marker_shown("ground9") and marker_shown("ground2")
    slider.fill("7")
    expect(row("ground2").locator("td.node")).to_have_text("—")
    expect(row("ground2")).to_contain_text("departed")
    expect(row("ground9").locator("td.node")).to_have_text(trajectories["ground9"][7])
    assert not marker_shown("ground2") and marker_shown("ground9")
    # The picture has no visit of either agent at a time it is absent.
    script = (
        "() => [...document.querySelectorAll('#plan-svg g.visit')]"
        ".map(g => [g.dataset.agent, g.dataset.times])"
    )
    for agent, times in page.evaluate(script):
        steps = [int(t) for part in times.split(",") for t in part.split("-")]
        if agent == "ground2":
            assert max(steps) <= 4, (agent, times)
        if agent == "ground9":
            assert min(steps) >= 4, (agent, times)
    assert tab.unexpected_problems() == []


def test_an_unknown_a_failed_and_a_cancelled_job_say_what_happened(server: Server, tab: Tab) -> None:
    """The badge of an unknown job stayed "…" (as if loading), a failed job's error was a grey line, and a
    job cancelled with a plan said "Finished"."""
    from playwright.sync_api import expect

    impossible = tiny_problem(9)
    impossible["agents"][0].update(task="F[0,1] <Goal>", required=True)  # the Goal is 2 moves away
    with server.client() as client:
        failed = client.post("/v1/jobs", params={"wait": 30}, json=impossible).json()
        assert (failed["status"], failed["plan_status"]) == ("failed", "infeasible"), failed
        running = client.post("/v1/jobs", json=long_problem(60)).json()
        wait_for(client, running["id"], lambda job: (job.get("progress") or {}).get("solutions", 0) >= 1)
        assert client.delete(f"/v1/jobs/{running['id']}").status_code in (200, 202)
        cancelled = wait_for(client, running["id"], finished)
    assert (cancelled["status"], cancelled["plan_status"]) == ("cancelled", "feasible"), cancelled

    page = tab.page
    page.goto(f"{server.url}/#job=00000000-0000-4000-8000-000000000000")
    expect(page.locator("#job-status")).to_have_text("not found")
    expect(page.locator("#job-error")).to_contain_text("HTTP 404")

    page.goto(f"{server.url}/#job={failed['id']}")
    expect(page.locator("#job-status")).to_have_text("failed")
    alert = page.locator("#job-error")
    expect(alert).to_contain_text("The job failed")
    expect(alert).to_contain_text(failed["error"])
    expect(alert).to_have_attribute("role", "alert")

    page.goto(f"{server.url}/#job={cancelled['id']}")
    expect(page.locator("#job-status")).to_have_text("cancelled")
    expect(page.locator("#job-message")).to_have_text(
        re.compile(r"^Cancelled with the best plan found before: feasible plan, objective -?\d+\.$")
    )
    expect(page.locator("#plan-svg svg")).to_have_count(1)
    assert tab.unexpected_problems() == []


def test_ticks_sit_under_their_times_and_replans_are_listed_apart(server: Server, tab: Tab) -> None:
    """On a horizon of 25 the ticks 0, 3, ..., 24 were spread over the whole slider, "24" where the thumb
    is at 25; the ", " between a job's replans was part of the links."""
    from playwright.sync_api import expect

    problem = {
        "environment": {"grid": {"rows": 3, "cols": 3}, "labels": {"Goal": ["2,2"]}},
        "agents": [{"id": "r", "start": "0,0", "task": "F[0,25] <Goal>"}],
        "options": {"time_limit_s": 10},
    }
    with server.client() as client:
        job = client.post("/v1/jobs", params={"wait": 30}, json=problem).json()
        assert job["status"] == "succeeded", job
        children = [
            client.post(
                f"/v1/jobs/{job['id']}/replan", params={"wait": 30}, json={"observation": {"time": t}}
            ).json()
            for t in (1, 2)
        ]
    page = tab.page
    page.goto(f"{server.url}/#job={job['id']}")
    expect(page.locator("#plan-svg svg")).to_have_count(1, timeout=SOLVE_TIMEOUT_MS)
    ticks = page.locator("#time-ticks span")
    labels = [int(text) for text in ticks.all_inner_texts()]
    assert labels == [0, 3, 6, 9, 12, 15, 18, 21, 25], labels
    track = page.locator("#time").bounding_box()
    assert track is not None
    inset = 0.35 * 16  # the thumb's half width the ticks are inset by (viewer.css)
    for i, t in enumerate(labels):
        box = ticks.nth(i).bounding_box()
        assert box is not None
        expected = track["x"] + inset + (track["width"] - 2 * inset) * t / 25
        assert abs(box["x"] + box["width"] / 2 - expected) < 2, (t, box, track)
    expect(page.locator("#replans-list a")).to_have_count(2)
    shown = page.locator("#replans-list").inner_text()
    names = sorted(page.locator("#replans-list a").all_inner_texts())
    assert sorted(shown.split(", ")) == names and "," not in "".join(names), shown
    assert {child["id"] for child in children} == set(
        page.locator("#replans-list a").evaluate_all("links => links.map(a => a.dataset.job)")
    )
    assert tab.unexpected_problems() == []
