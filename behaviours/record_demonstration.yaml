# Pepper records an expert's demonstration of an exercise (coach record --robot).
#
# Edit this file, then check it:  coach behaviour validate behaviours/record_demonstration.yaml
# and look at it:                 coach behaviour diagram behaviours/record_demonstration.yaml
#
# The same format as the coaching behaviour (behaviours/squat_coach.yaml explains it). Pepper
# asks the expert to step into view and to stand still, then to perform the exercise; each rep
# found is counted aloud. After coaching.reps reps (coach record --reps overrides it), or a touch
# of Pepper's head, the reps are compared and Pepper says whether they were consistent.

name: record_demonstration
initial: idle
languages: [en, de]

coaching:
  reps: 3               # repetitions the expert is asked to perform
  language: en          # the language Pepper speaks unless --language chooses another
  exercise: squat       # the exercise recorded (coach record --exercise names it)

# The events the recording fires at the machine.
triggers:
  start: the recording starts
  stop: the expert touched Pepper's head (or the operator stopped the recording)
  person_seen: a person is detected in the camera image
  positioned: the person is framed well (every joint inside, centred, facing Pepper, at a good distance)
  person_lost: nobody has been visible for a while
  recording: the expert has stood still; the demonstration is being recorded
  rep_done: one more complete repetition was found in the demonstration
  count_done: Pepper finished counting the repetition
  checked: the repetitions were compared
  verdict_done: Pepper finished saying whether the repetitions were consistent
  farewell_done: Pepper finished saying goodbye
  timeout: a state's own timer ran out

# The questions transitions may ask; the recording implements each.
conditions:
  is_positioned: the person is framed well right now
  in_view: every joint of the person is in the frame right now, though they may stand off-centre or turned
  demo_started: the expert has stood still and the demonstration is being recorded
  all_reps_done: coaching.reps repetitions were found
  no_reps: no complete repetition was found
  one_rep: exactly one complete repetition was found (nothing to compare it with)
  reps_consistent: the repetitions agree (no joint farther apart than the warning spread)
  reps_usable: the repetitions are close enough to be learnt (within the refusal spread)

states:
  idle:
    description: waiting for the recording to start
    "on":
      start: recording

  recording:
    description: the expert in front of Pepper, from greeting to the last repetition
    initial: greet
    "on":
      stop: check
      person_lost: positioning
    states:
      greet:
        say: greet
        gesture: wave
        timeout: {seconds: 20, trigger: timeout}
        "on":
          person_seen:
            - {to: still, if: is_positioned}
            - positioning
          timeout: positioning

      positioning:
        description: the tablet mirrors the camera; the expert steps until framed well
        say: position
        gesture: frame
        timeout: {seconds: 15, trigger: timeout}
        "on":
          positioned:
            - {to: demonstrate, if: demo_started}
            - still
          timeout:                      # after one hint, an expert wholly in view is recorded where they stand
            - {to: still, if: in_view}
            - positioning               # cut off: repeat the hint

      still:
        description: the expert stands still, so that Pepper knows their standing pose
        say: still
        timeout: {seconds: 15, trigger: timeout}
        "on":
          recording: demonstrate
          timeout: still

      demonstrate:
        description: the expert performs the exercise; each repetition is counted aloud
        initial: rep
        say: demonstrate
        states:
          rep:
            description: the expert performs a repetition
            timeout: {seconds: 40, trigger: timeout}
            "on":
              rep_done: count
              timeout: check             # nothing for a long while: compare what was recorded
          count:
            description: Pepper counts the repetition aloud
            say: count
            done: count_done
            timeout: {seconds: 4, trigger: count_done}
            "on":
              count_done:
                - {to: check, if: all_reps_done}
                - rep

  check:
    description: the repetitions are compared (a moment of silence)
    timeout: {seconds: 30, trigger: timeout}
    "on":
      checked:
        - {to: norep, if: no_reps}
        - {to: single, if: one_rep}
        - {to: consistent, if: reps_consistent}
        - {to: inconsistent, if: reps_usable}
        - refused
      timeout: farewell

  consistent:
    say: consistent
    gesture: cheer
    done: verdict_done
    timeout: {seconds: 10, trigger: verdict_done}
    "on":
      verdict_done: farewell

  inconsistent:
    description: learnt, but the repetitions differed enough for the coach to flag one against another
    say: inconsistent
    done: verdict_done
    timeout: {seconds: 10, trigger: verdict_done}
    "on":
      verdict_done: farewell

  refused:
    description: the repetitions were too different to be one exercise; nothing is learnt
    say: refused
    done: verdict_done
    timeout: {seconds: 10, trigger: verdict_done}
    "on":
      verdict_done: farewell

  single:
    say: single
    done: verdict_done
    timeout: {seconds: 10, trigger: verdict_done}
    "on":
      verdict_done: farewell

  norep:
    say: norep
    done: verdict_done
    timeout: {seconds: 10, trigger: verdict_done}
    "on":
      verdict_done: farewell

  farewell:
    say: farewell
    gesture: wave
    done: farewell_done
    timeout: {seconds: 10, trigger: farewell_done}
    "on":
      farewell_done: idle

# Placeholders in {braces} are filled by the recording: {count} repetitions found so far,
# {reps} asked for, {remaining} still to do, {joint} the body part that differed most between
# the repetitions (named by the phrase joint_<part>), {move} the phrase move_* of the latest
# positioning check. When a state's words and gesture are done it fires its "done" trigger.
phrases:
  greet:
    en: ["Hello! I will learn a new exercise from you.", "Hi! Please show me how the exercise is done."]
    de: ["Hallo! Ich lerne jetzt eine neue Übung von dir.", "Hi! Bitte zeig mir, wie die Übung geht."]
  position:
    en: ["Please {move}, until you see your whole body on my tablet.", "Almost there: please {move}."]
    de: ["Bitte {move}, bis du dich ganz auf meinem Tablet siehst.", "Fast geschafft: bitte {move}."]
  move_left:
    en: ["take a step to your left"]
    de: ["geh einen Schritt nach links"]
  move_right:
    en: ["take a step to your right"]
    de: ["geh einen Schritt nach rechts"]
  move_back:
    en: ["take a step back"]
    de: ["geh einen Schritt zurück"]
  move_closer:
    en: ["take a step towards me"]
    de: ["komm einen Schritt näher"]
  move_turn_left:
    en: ["turn a little to your left, to face me"]
    de: ["dreh dich ein wenig nach links, zu mir hin"]
  move_turn_right:
    en: ["turn a little to your right, to face me"]
    de: ["dreh dich ein wenig nach rechts, zu mir hin"]
  move_still:
    en: ["stand still for a moment"]
    de: ["bleib kurz ruhig stehen"]
  move_view:
    en: ["come and stand in front of me", "step into my view"]
    de: ["stell dich vor mich", "komm in mein Blickfeld"]
  still:
    en: ["Good. Now stand still for a moment.", "Please stand still for a second."]
    de: ["Gut. Bleib jetzt kurz ruhig stehen.", "Bitte bleib eine Sekunde still stehen."]
  demonstrate:
    en: ["Now show me the exercise {reps} times, slowly. I will count."]
    de: ["Zeig mir die Übung jetzt {reps} Mal, langsam. Ich zähle mit."]
  count:
    en: ["{count}.", "That's {count}."]
    de: ["{count}.", "Das war {count}."]
  consistent:
    en: ["Thank you! Your {count} repetitions were consistent. I have learnt the exercise."]
    de: ["Danke! Deine {count} Wiederholungen waren gleichmäßig. Ich habe die Übung gelernt."]
  inconsistent:
    en: ["Thank you. I have learnt it, but your repetitions differed, mostly in the {joint}. You may want to record it again."]
    de: ["Danke. Ich habe sie gelernt, aber deine Wiederholungen waren verschieden, vor allem bei {joint}. Nimm sie besser noch einmal auf."]
  refused:
    en: ["Your repetitions were too different, mostly in the {joint}, so I did not learn them. Let's record again."]
    de: ["Deine Wiederholungen waren zu verschieden, vor allem bei {joint}, deshalb habe ich sie nicht gelernt. Nehmen wir sie noch einmal auf."]
  single:
    en: ["Thank you! I have learnt the exercise from one repetition."]
    de: ["Danke! Ich habe die Übung aus einer Wiederholung gelernt."]
  norep:
    en: ["I did not see a complete repetition, so I learnt nothing. Please start and end standing."]
    de: ["Ich habe keine vollständige Wiederholung gesehen und nichts gelernt. Bitte fang im Stehen an und hör im Stehen auf."]
  farewell:
    en: ["Goodbye!", "See you soon!"]
    de: ["Tschüss!", "Bis bald!"]
  joint_arms:
    en: ["arms"]
    de: ["Arme"]
  joint_head:
    en: ["head"]
    de: ["Kopf"]
  joint_legs:
    en: ["legs"]
    de: ["Beine"]
  joint_upper_body:
    en: ["upper body"]
    de: ["Oberkörper"]
  joint_feet:
    en: ["feet"]
    de: ["Füße"]
  joint_tempo:
    en: ["tempo"]
    de: ["Tempo"]

# Arm-only animations, as in the coaching behaviour.
gestures:
  wave:
    description: the right hand waves hello
    joints:
      RShoulderPitch: {angles: [-0.6, -0.6, 1.55], times: [1.0, 3.0, 4.2]}
      RShoulderRoll: {angles: [-0.35, -0.35, -0.15], times: [1.0, 3.0, 4.2]}
      RElbowYaw: {angles: [1.4, 1.2], times: [1.0, 4.2]}
      RElbowRoll: {angles: [1.0, 0.4, 1.0, 0.4, 0.5], times: [1.0, 1.6, 2.2, 2.8, 4.2]}
      RHand: {angles: [1.0, 0.6], times: [1.0, 4.2]}
  frame:
    description: both arms open a little, showing the space to stand in
    joints:
      LShoulderPitch: {angles: [0.9, 0.9, 1.55], times: [1.2, 2.6, 3.6]}
      LShoulderRoll: {angles: [0.7, 0.7, 0.15], times: [1.2, 2.6, 3.6]}
      RShoulderPitch: {angles: [0.9, 0.9, 1.55], times: [1.2, 2.6, 3.6]}
      RShoulderRoll: {angles: [-0.7, -0.7, -0.15], times: [1.2, 2.6, 3.6]}
      LHand: {angles: [1.0, 0.6], times: [1.2, 3.6]}
      RHand: {angles: [1.0, 0.6], times: [1.2, 3.6]}
  cheer:
    description: both fists go up
    joints:
      LShoulderPitch: {angles: [-0.8, -0.8, 1.55], times: [0.9, 2.0, 3.2]}
      RShoulderPitch: {angles: [-0.8, -0.8, 1.55], times: [0.9, 2.0, 3.2]}
      LElbowRoll: {angles: [-1.2, -1.2, -0.5], times: [0.9, 2.0, 3.2]}
      RElbowRoll: {angles: [1.2, 1.2, 0.5], times: [0.9, 2.0, 3.2]}
      LHand: {angles: [0.1, 0.1, 0.6], times: [0.9, 2.0, 3.2]}
      RHand: {angles: [0.1, 0.1, 0.6], times: [0.9, 2.0, 3.2]}
