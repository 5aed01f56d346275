# yaml-language-server: $schema=../schemas/task.schema.json
version: 1
task: open_valve
bundle: open_valve.bundle            # relative to this file
tree:
  selector:
    name: do_or_recover
    children:
      - sequence:
          name: open_valve
          children:
            - navigate: {timeout_s: 120}
            - retry:                  # bounded by beta; never retries a fatal reason
                attempts: 5
                child:
                  ipe: {alpha: {translation_m: 0.002, rotation_deg: 0.5}}
            - adapt_path: {}
            - plan_and_execute: {speed_scale: 0.5}
      - sequence:
          name: recover
          children:
            - stop_arm: {}
            - move_named: {pose: stow}
            - fail: {}               # the task still ends as a failure, with its reason
