"""Contact with static colliders: geometry (`colliders`), the response that keeps a
step's end outside them (`response`), the wrapper that gives any anchored-body
simulator contact (`simulator`), the rigid frame's projection (`rigid`) and the wrapper
for free-floating bodies (`floating`), several bodies stepped together with contact
between them (`bodies`), the figures of a run (`measure`), and the
scene's ``[[colliders]]`` tables (`tables`). docs/contact.md describes the model and
its measured figures."""
