"""Placeholder main job: replaced by the policy smoke run once the policy core lands."""

if __name__ == "__main__":
    raise SystemExit("the policy core has not landed yet")
